"""MAVEN's agent (Mahajan et al. 2019): the shared GRU agent with a latent z that commits it to a mode of play.

z is one of ``noise_dim`` values, drawn once per episode from the *hierarchical* noise policy
p(z | s_0) (an MLP of 128 ReLU units over the initial state, trained by REINFORCE on episode
returns in ``algo/maven_learner.py``) or uniformly (``actor.noise_policy=uniform``, the authors'
SMAC config). It reaches the agent as a one-hot block at the end of the input (o || u_{t-1} ||
id || z): fc1 and the GRU read o || u_{t-1} || id as the plain agent does, and the output layer is
made by a hypernetwork from (id, z), so each z is a different linear read-out of the same history:

    Q_a(tau^a_t, . ; z) = W(id_a, z) h^a_t + b(id_a, z),   [W | b] = Linear([id_a || z])

(the authors' ``noise_rnn_agent`` with hyper=True, plus the bias of MARL-Algorithms' BootstrappedRNN).
The noise policy is a submodule, so the parameter vector that workers adopt (and DE evolves) holds it
after the agent's own layers: fc1, rnn, fc2 (the hypernetwork), noise_policy.
"""

from __future__ import annotations

import torch
from torch import nn

from coma_dist.nn.actor import RNNActor

NOISE_POLICY_HIDDEN = 128  # the authors' reinforce_hierarchial.Policy (affine1: state -> 128)


class NoiseRNNActor(RNNActor):
    """Q_a(tau^a, . ; z) from the GRU history, with the read-out a hypernetwork of (agent id, z)."""

    def __init__(
        self,
        input_dim: int,
        hidden_dim: int,
        n_actions: int,
        noise_dim: int,
        id_dim: int,
        state_dim: int,
        learned: bool,
    ) -> None:
        self.noise_dim, self.id_dim, self.state_dim, self.learned = noise_dim, id_dim, state_dim, learned
        super().__init__(input_dim, hidden_dim, n_actions)
        self.noise_policy = (
            nn.Sequential(
                nn.Linear(state_dim, NOISE_POLICY_HIDDEN), nn.ReLU(), nn.Linear(NOISE_POLICY_HIDDEN, noise_dim)
            )
            if learned
            else None
        )

    def body_dim(self) -> int:
        return self.input_dim - self.noise_dim

    def make_head(self) -> nn.Module:
        return nn.Linear(self.id_dim + self.noise_dim, self.hidden_dim * self.n_actions + self.n_actions)

    def read_out(self, h: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        """h [..., H], inputs [..., in] ending in the key k = id || z -> W(k) h + b(k) [..., A].

        W(k) is linear in k (W(k) = sum_j k_j M_j + M_0, M the hypernetwork's weight columns and bias as
        [A, H]), so W(k) h = sum_j k_j (M_j h) + M_0 h: one [H, A*K] matmul of h and a weighted sum over
        the K key columns, instead of making an [A, H] matrix for every row (measured on 3m: a MAVEN train
        call then costs 1.3x QMIX's, discriminator and wider mixer included, instead of 1.8x).
        """
        a, hid = self.n_actions, self.hidden_dim
        key = inputs[..., self.input_dim - self.id_dim - self.noise_dim :]  # [..., K]
        w, bias, cut = self.fc2.weight, self.fc2.bias, a * hid
        per_key = h @ w[:cut].view(a, hid, -1).permute(1, 0, 2).reshape(hid, -1)  # [..., A*K]: M_j h
        q = (per_key.unflatten(-1, (a, -1)) * key.unsqueeze(-2)).sum(-1)  # sum_j k_j M_j h
        return q + h @ bias[:cut].view(a, hid).T + key @ w[cut:].T + bias[cut:]

    def agent_parameters(self) -> list[nn.Parameter]:
        """The agent's layers without the noise policy (which learns from returns, not from the TD loss)."""
        skip = {id(p) for p in self.noise_policy.parameters()} if self.noise_policy is not None else set()
        return [p for p in self.parameters() if id(p) not in skip]

    def noise_probs(self, state: torch.Tensor) -> torch.Tensor:
        """p(z | s_0) [..., Z] for initial states [..., S] (uniform without a learned policy)."""
        if self.noise_policy is None:
            return torch.full((*state.shape[:-1], self.noise_dim), 1.0 / self.noise_dim, device=state.device)
        return torch.softmax(self.noise_policy(state), dim=-1)

    @torch.no_grad()
    def sample_noise(self, state: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """One z per initial state [B, S] -> [B] int64 (on the CPU: the collectors' generators are CPU ones)."""
        probs = self.noise_probs(state.to(self.fc1.weight.device)).cpu()
        return torch.multinomial(probs, 1, generator=generator).squeeze(-1)

    def blank_twin(self) -> NoiseRNNActor:
        twin = NoiseRNNActor(
            self.input_dim, self.hidden_dim, self.n_actions, self.noise_dim, self.id_dim, self.state_dim, self.learned
        )
        return twin.to(self.fc1.weight.device)
