"""One decentralised acting step of the shared actor for B battles x N agents at once.

``act`` is the reference: torch in, torch out, built from ``coma_dist.algo.action_selection``
(rollouts, evaluation, the learner's oracle tests). ``BatchActing`` is the streaming
collector's hot path: the same numbers, bit for bit, from numpy in to numpy out. At the
worker's 8 battles the step is a few microseconds of arithmetic spread over dozens of
tiny torch calls, each paying dispatch and conversion costs, so it keeps a persistent
input buffer (o || u_{t-1} || id, the ids written once and the last actions set in place),
runs only the actor and the softmax in torch, and does the epsilon floor, the sampling race
and the bookkeeping in a handful of numpy operations. Exactness rests on:

* the floor ``(1 - eps) * softmax + eps * avail / |avail|`` is float32 arithmetic with the
  scalars rounded to float32 first, as torch's CPU kernels do with a Python scalar;
* ``torch.multinomial(p, 1)`` is the exponential race ``argmax(p / q)``, ``q = empty_like(p)
  .exponential_(1, generator)`` (its one-sample fast path), so drawing ``q`` from the same
  generator into a tensor of the same shape and dividing in float32 gives the same action
  and leaves the generator in the same state.

``tests/train/test_acting.py`` checks both against ``act``.
"""

from __future__ import annotations

import numpy as np
import torch

from coma_dist.algo.action_selection import behaviour_policy, greedy_actions, sample_actions
from coma_dist.config import ActorConfig
from coma_dist.nn.actor import RNNActor
from coma_dist.nn.inputs import build_actor_inputs


def act(
    actor: RNNActor,
    actor_cfg: ActorConfig,
    obs: torch.Tensor,
    avail: torch.Tensor,
    last_onehot: torch.Tensor,
    hidden: torch.Tensor,
    epsilon: float,
    generator: torch.Generator | None,
    greedy: bool = False,
    noise: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """obs [B, N, O], avail [B, N, A], last_onehot [B, N, A], hidden [B*N, H], MAVEN's z one-hot [B, Z] (its
    agent only) -> (actions [B, N], probability of each chosen action [B, N], new hidden [B*N, H])."""
    b, n, a = avail.shape
    inputs = build_actor_inputs(obs, last_onehot, n, actor_cfg, noise).reshape(b * n, -1)
    logits, hidden = actor(inputs, hidden)
    probs = behaviour_policy(logits.reshape(b, n, a), avail, epsilon, actor_cfg.action_selector)
    actions = greedy_actions(probs, avail) if greedy else sample_actions(probs, generator)
    return actions, probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1), hidden


def draw_noise(actor: RNNActor, state: np.ndarray, generator: torch.Generator | None) -> np.ndarray:
    """MAVEN's z for battles that start now, from their initial states [B', S] -> [B'] int64."""
    return actor.sample_noise(torch.from_numpy(np.ascontiguousarray(state)), generator).numpy()


class BatchActing:
    """``act`` for a fixed B x N on numpy arrays, with the last actions kept in its input buffer.

    ``last_onehot`` [B, N, A] is the previous action of every agent (zeros after a reset); the
    call updates it to the actions it chose, ``forget`` zeroes the battles that restart. MAVEN's z
    sits at the end of the same buffer, set per battle by ``set_noise``.
    """

    def __init__(
        self,
        actor: RNNActor,
        actor_cfg: ActorConfig,
        n_envs: int,
        n_agents: int,
        n_actions: int,
        obs_dim: int,
        device: torch.device,
    ) -> None:
        b, n, a = n_envs, n_agents, n_actions
        self.actor, self.actor_cfg, self.device = actor, actor_cfg, device
        self.n_agents, self.obs_dim = n, obs_dim
        z = actor_cfg.noise_dim
        width = obs_dim + a * actor_cfg.obs_last_action + n * actor_cfg.obs_agent_id + z
        self.inputs = np.zeros((b, n, width), np.float32)  # o || u_{t-1} || id || z, pymarl's block order
        if actor_cfg.obs_agent_id:
            self.inputs[:, :, width - z - n : width - z] = np.eye(n, dtype=np.float32)
        self.noise_onehot = self.inputs[:, :, width - z :]  # [B, N, Z], a view (empty for the plain agent)
        self.last_onehot = (
            self.inputs[:, :, obs_dim : obs_dim + a] if actor_cfg.obs_last_action else np.zeros((b, n, a), np.float32)
        )
        self._last_flat = self.last_onehot.reshape(b * n, a)  # a view either way
        self._inputs_t = torch.from_numpy(self.inputs).view(b * n, width)  # shares the buffer's memory
        self._noise = torch.empty(b * n, a)  # the exponential race's q, drawn in place each step
        self._noise_np = self._noise.numpy()
        self._unavail = np.zeros((b * n, a), bool)
        self._unavail_t = torch.from_numpy(self._unavail)  # shares the mask's memory
        self._rows = np.arange(b * n)
        self._mode = torch.inference_mode()  # one context object, entered each call (no per-call construction)
        self.cpu = device.type == "cpu"
        self.epsilon_greedy = actor_cfg.action_selector == "epsilon_greedy"

    def _greedy_onehot(self, masked: torch.Tensor) -> np.ndarray:
        """The epsilon-greedy policy before its floor: 1 on the best available action (the first of ties)."""
        best = np.zeros(masked.shape, np.float32)
        best[self._rows, masked.argmax(dim=-1).numpy()] = 1.0
        return best

    def __call__(
        self,
        obs: np.ndarray,
        avail: np.ndarray,
        hidden: torch.Tensor,
        epsilon: float,
        generator: torch.Generator | None,
    ) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
        """obs [B, N, O] float32, avail [B, N, A] bool, hidden [B*N, H]
        -> (actions [B, N] int64, chosen probabilities [B, N] float32, new hidden [B*N, H])."""
        self.inputs[:, :, : self.obs_dim] = obs
        if not self.cpu:
            return self._on_device(avail, hidden, epsilon, generator)
        b, n, a = avail.shape
        avail = avail.astype(bool, copy=False).reshape(b * n, a)  # the protocol's dtype
        with self._mode:
            logits, hidden = self.actor(self._inputs_t, hidden)
            np.logical_not(avail, out=self._unavail)
            masked = logits.masked_fill_(self._unavail_t, float("-inf"))
            probs = self._greedy_onehot(masked) if self.epsilon_greedy else torch.softmax(masked, dim=-1).numpy()
            self._noise.exponential_(generator=generator)
        if epsilon != 0:  # the floor (at 0, masked_policy returns the softmax itself)
            probs *= np.float32(1 - epsilon)
            probs += avail * (np.float32(epsilon) / avail.sum(axis=-1, keepdims=True, dtype=np.float32))
        actions = np.divide(probs, self._noise_np).argmax(axis=-1)
        chosen = probs[self._rows, actions]
        if not chosen.min() > 0:  # nan too: then raise what the reference raises for the same input
            _refuse(avail)
        self._last_flat.fill(0.0)
        self._last_flat[self._rows, actions] = 1.0
        return actions.reshape(b, n), chosen.reshape(b, n), hidden

    def _on_device(
        self, avail: np.ndarray, hidden: torch.Tensor, epsilon: float, generator: torch.Generator | None
    ) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
        """Off the CPU: ``act``'s torch path on the device (numpy views of device memory do not exist)."""
        b, n, a = avail.shape
        with self._mode:
            inputs = self._inputs_t.to(self.device)
            logits, hidden = self.actor(inputs, hidden)
            avail_t = torch.from_numpy(avail).to(self.device)
            probs = behaviour_policy(logits.reshape(b, n, a), avail_t, epsilon, self.actor_cfg.action_selector)
            actions_t = sample_actions(probs, generator)
            chosen = probs.gather(-1, actions_t.unsqueeze(-1)).squeeze(-1)
        actions = actions_t.cpu().numpy()
        self._last_flat.fill(0.0)
        self._last_flat[self._rows, actions.reshape(-1)] = 1.0
        return actions, chosen.cpu().numpy(), hidden

    def set_noise(self, battles: np.ndarray, z: np.ndarray) -> None:
        """Battles ``battles`` (indices) act with the latents ``z`` [len(battles)] from now on."""
        self.noise_onehot[battles] = 0.0
        self.noise_onehot[battles, :, z] = 1.0

    def forget(self, battles: np.ndarray) -> None:
        """Zero the last actions of restarting battles (bool [B])."""
        self.last_onehot[battles] = 0.0


def _refuse(avail: np.ndarray) -> None:
    """A draw picked a zero-probability action: raise the reference's error for the same input."""
    if not avail.any(axis=-1).all():
        raise ValueError("a row has no available action; every agent needs at least one (e.g. no-op)")
    raise RuntimeError("probability tensor contains either `inf`, `nan` or element < 0")
