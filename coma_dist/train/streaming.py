"""Streaming rollouts: B battles kept running; each call returns the next K finished episodes.

The synchronous collector (``rollout.py``) plays one episode per battle and waits
for the slowest, so on 3m about half of its battle-steps are spent on battles that
have already ended. Here a battle that ends is reset right after the step that
saw its final observation, so every battle-step is a real one. Episodes finish in
a fixed order (step, then battle index), so runs stay deterministic; episodes that
finish beyond the K needed wait in a queue for the next batch, and episodes in
progress carry over, so no episode is ever dropped (short episodes are not
favoured over the long run). K (``batch_episodes``) may be smaller than B: more
battles amortise the per-step cost while updates stay frequent; an episode then
spans a few updates, a small policy lag of the kind the distributed learner has.

Per step, for every battle: read obs/avail/state -> one actor forward -> record the
row -> step. A battle whose episode ended at the previous step is frozen, so its
row is the final observation and its sampled action the never-executed bootstrap
action (``coma_dist/algo/episode.py``); it is then reset, with its GRU state and
last action zeroed.

The same collector runs inline (``collect``: the next K episodes as a batch) and in
``coma-worker`` (``step`` + ``pop_finished``: ship episodes as soon as they end). Each
row is tagged with ``policy_version`` and the epsilon that chose its action: a worker
adopts new parameters between steps, so one episode can span several versions.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from coma_dist.algo.episode import EpisodeBatch
from coma_dist.config import ActorConfig
from coma_dist.envs.protocol import EnvInfo, MultiAgentEnv
from coma_dist.nn.actor import RNNActor
from coma_dist.train.acting import BatchActing, draw_noise
from coma_dist.train.episodes import (
    ROW_FIELDS,
    STEP_FIELDS,
    TAG_FIELDS,
    EpisodeStats,
    episode_buffers,
    episodes_to_batch,
)


class StreamingCollector:
    def __init__(
        self,
        env: MultiAgentEnv,
        actor: RNNActor,
        actor_cfg: ActorConfig,
        env_info: EnvInfo,
        device: torch.device,
        generator: torch.Generator,
        batch_episodes: int | None = None,
    ) -> None:
        self.env, self.actor_cfg, self.info = env, actor_cfg, env_info
        self.batch_episodes = batch_episodes or env_info["n_envs"]
        self.device, self.generator = device, generator
        b, n, a = env_info["n_envs"], env_info["n_agents"], env_info["n_actions"]
        self.n_envs, self.n_agents, self.n_actions = b, n, a
        self.acting = BatchActing(actor, actor_cfg, b, n, a, env_info["obs_shape"], device)
        self._set_buffers(episode_buffers(env_info, b))
        self.t = np.zeros(b, np.int64)  # each battle's current row
        self.ended = np.zeros(b, bool)  # the battle's episode ended at the previous step
        self.returns = np.zeros(b, np.float64)
        self.won = np.zeros(b, bool)
        self.hidden = actor.init_hidden(b * n).to(device)
        self.finished: deque[dict] = deque()
        self.started = False
        self.noise_dim = actor_cfg.noise_dim  # MAVEN's latent: one z per episode, drawn at its first step
        self.z = np.zeros(b, np.int64)  # each battle's z
        self.fresh = np.ones(b, bool)  # the battle's episode starts at its next step and has no z yet
        self.policy_version = 0  # set by the owner when the actor's parameters change

    def _set_buffers(self, buf: dict[str, np.ndarray]) -> None:
        """Adopt ``buf`` (``episode_buffers``' layout) as flat [B * rows, ...] arrays, one row index for all.

        The per-step fields get a spare last row per battle (never written), so that battle i's row t is
        at i * rows + t in every field: each write takes one precomputed index, not two (or two kinds).
        ``self.buf`` keeps the [B, rows(-1), ...] layout as views (checkpoints, episodes).
        """
        b, rows = self.n_envs, buf["obs"].shape[1]
        self.buf, self._flat = {}, {}
        for k, v in buf.items():
            full = v
            if v.shape[1] != rows:  # a per-step field: rows - 1
                full = np.zeros((b, rows) + v.shape[2:], v.dtype)
                full[:, : v.shape[1]] = v
            self.buf[k] = full[:, : v.shape[1]]
            self._flat[k] = full.reshape(b * rows, *v.shape[2:])
        self._row0 = np.arange(b) * rows  # battle i's row 0 in the flat fields

    @property
    def actor(self) -> RNNActor:
        return self.acting.actor

    @actor.setter
    def actor(self, actor: RNNActor) -> None:  # the acting step holds the actor
        self.acting.actor = actor

    @property
    def last_onehot(self) -> torch.Tensor:
        """Every agent's previous action, one-hot [B, N, A] (zeros after a reset); a view of the actor's input."""
        return torch.from_numpy(self.acting.last_onehot)

    def collect(self, epsilon: float) -> tuple[EpisodeBatch, EpisodeStats]:
        """Step until K episodes have finished; return them as one batch (the inline trainer's call)."""
        while len(self.finished) < self.batch_episodes:
            self.step(epsilon)
        episodes = self.pop_finished(self.batch_episodes)
        self.last_episodes_versions = [e["version"] for e in episodes]  # for the caller's policy-lag tally
        return episodes_to_batch(episodes), episode_stats(episodes)

    def pop_finished(self, max_episodes: int | None = None) -> list[dict]:
        """Up to ``max_episodes`` finished episodes, oldest first (all when None)."""
        k = len(self.finished) if max_episodes is None else min(max_episodes, len(self.finished))
        return [self.finished.popleft() for _ in range(k)]

    def discard_in_progress(self) -> None:
        """Restart every battle (e.g. after adopting another learner's parameters); finished episodes stay."""
        self.env.reset()
        self.started = True
        self.ended[:] = False
        self.t[:], self.returns[:], self.won[:] = 0, 0.0, False
        self.hidden = torch.zeros_like(self.hidden)
        self.acting.last_onehot[...] = 0.0
        self.fresh[:] = True

    def step(self, epsilon: float) -> int:
        """One batched step of every battle; returns the env steps taken (battles that were live).

        Written as few whole-batch numpy operations as possible: at a worker's 8 battles the per-call
        cost of each small operation, not the arithmetic, is what the step spends outside the env.
        """
        if not self.started:
            self.env.reset()
            self.started = True
        env, flat, done = self.env, self._flat, self.ended
        obs, avail, state = env.get_obs(), env.get_avail_actions(), env.get_state()
        if self.noise_dim and self.fresh.any():
            self._draw_noise(state)
        actions, chosen_p, self.hidden = self.acting(obs, avail, self.hidden, epsilon, self.generator)
        rows = self._row0 + self.t
        flat["obs"][rows], flat["avail"][rows], flat["actions"][rows] = obs, avail, actions
        flat["state"][rows] = state
        flat["probs"][rows], flat["version"][rows], flat["epsilon"][rows] = chosen_p, self.policy_version, epsilon
        if done.any():
            return self._step_some_ended(done, rows, actions)
        result = env.step(actions)
        flat["reward"][rows], flat["terminated"][rows], flat["truncated"][rows] = (
            result.reward,
            result.terminated,
            result.truncated,
        )
        self.returns += result.reward
        self.won |= result.battle_won
        self.t += 1
        self.ended = result.terminated | result.truncated
        return self.n_envs

    def _step_some_ended(self, done: np.ndarray, rows: np.ndarray, actions: np.ndarray) -> int:
        """The rest of a step in which some battles are frozen on their final row: queue their episodes, step,
        record the live battles, reset the frozen ones (GRU state and last action zeroed)."""
        ended = np.flatnonzero(done)
        for i in ended.tolist():
            self.finished.append(self._episode(i))
        result = self.env.step(actions)
        flat, live = self._flat, ~done
        rows = rows[live]
        flat["reward"][rows], flat["terminated"][rows], flat["truncated"][rows] = (
            result.reward[live],
            result.terminated[live],
            result.truncated[live],
        )
        self.returns[live] += result.reward[live]
        self.won[live] |= result.battle_won[live]
        self.t[live] += 1
        ended_now = live & (result.terminated | result.truncated)
        self.env.reset(env_mask=done)
        self._forget(done)
        self.t[ended], self.returns[ended], self.won[ended] = 0, 0.0, False
        self.ended = ended_now
        return self.n_envs - ended.size

    def _draw_noise(self, state: np.ndarray) -> None:
        """MAVEN: a z for each battle whose episode starts now, from p(z | s_0), into the actor's input."""
        starting = np.flatnonzero(self.fresh)
        self.z[starting] = draw_noise(self.actor, state[starting], self.generator)
        self.acting.set_noise(starting, self.z[starting])
        self.fresh[starting] = False

    def _forget(self, battles: np.ndarray) -> None:
        """Zero the GRU state and last action of restarting battles (bool [B])."""
        self.acting.forget(battles)
        self.fresh |= battles
        if self.hidden.device.type == "cpu":  # the actor's fresh output, zeroed in place through a numpy view
            self.hidden.numpy()[np.repeat(battles, self.n_agents)] = 0.0
            return
        fresh = torch.from_numpy(battles).to(self.hidden.device)
        b, n = self.n_envs, self.n_agents
        self.hidden = self.hidden.reshape(b, n, -1).masked_fill(fresh[:, None, None], 0.0).reshape(b * n, -1)

    def _episode(self, i: int) -> dict:
        length = int(self.t[i])
        buf = self.buf
        episode = {k: buf[k][i, : length + 1].copy() for k in ROW_FIELDS + TAG_FIELDS}
        episode.update({k: buf[k][i, :length].copy() for k in STEP_FIELDS})
        episode.update({"length": length, "return": float(self.returns[i]), "won": bool(self.won[i])})
        episode["noise"] = int(self.z[i])
        return episode

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "buf": {k: torch.from_numpy(v.copy()) for k, v in self.buf.items()},
            "t": torch.from_numpy(self.t.copy()),
            "ended": torch.from_numpy(self.ended.copy()),
            "returns": torch.from_numpy(self.returns.copy()),
            "won": torch.from_numpy(self.won.copy()),
            "hidden": self.hidden.cpu().clone(),
            "last_onehot": torch.from_numpy(self.acting.last_onehot.copy()),
            "finished": [
                {k: (torch.from_numpy(v) if isinstance(v, np.ndarray) else v) for k, v in e.items()}
                for e in self.finished
            ],
            "started": self.started,
            "noise": torch.from_numpy(self.z.copy()),
            "fresh": torch.from_numpy(self.fresh.copy()),
        }

    def load_state_dict(self, sd: dict) -> None:
        self._set_buffers({k: v.numpy().copy() for k, v in sd["buf"].items()})
        self.t, self.ended = sd["t"].numpy().copy(), sd["ended"].numpy().copy()
        self.returns, self.won = sd["returns"].numpy().copy(), sd["won"].numpy().copy()
        self.hidden = sd["hidden"].to(self.device)
        self.acting.last_onehot[...] = sd["last_onehot"].numpy()
        self.finished = deque(
            {k: (v.numpy() if isinstance(v, torch.Tensor) else v) for k, v in e.items()} for e in sd["finished"]
        )
        self.started = bool(sd["started"])
        if "noise" in sd:  # checkpoints from before MAVEN hold no latent (and need none)
            self.z, self.fresh = sd["noise"].numpy().copy(), sd["fresh"].numpy().copy()
            if self.noise_dim:
                live = np.flatnonzero(~self.fresh)
                self.acting.set_noise(live, self.z[live])


def episode_stats(episodes: list[dict]) -> EpisodeStats:
    return EpisodeStats(
        returns=np.array([e["return"] for e in episodes], np.float64),
        lengths=np.array([e["length"] for e in episodes], np.int64),
        won=np.array([e["won"] for e in episodes], bool),
    )
