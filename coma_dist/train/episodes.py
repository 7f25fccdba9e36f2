"""Finished episodes and how they become an :class:`EpisodeBatch` (shared by both collectors)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from coma_dist.algo.episode import EpisodeBatch

ROW_FIELDS = ("obs", "state", "avail", "actions", "probs")  # T+1 rows per episode
STEP_FIELDS = ("reward", "terminated", "truncated")  # T rows per episode
TAG_FIELDS = ("version", "epsilon")  # T+1 rows: the policy version and epsilon that chose each row's action


def episode_buffers(info: dict, n_envs: int) -> dict[str, np.ndarray]:
    """Per-battle row buffers long enough for the longest episode (limit steps + the final row)."""
    b, n, a, rows = n_envs, info["n_agents"], info["n_actions"], info["episode_limit"] + 1
    return {
        "obs": np.zeros((b, rows, n, info["obs_shape"]), np.float32),
        "state": np.zeros((b, rows, info["state_shape"]), np.float32),
        "avail": np.zeros((b, rows, n, a), bool),
        "actions": np.zeros((b, rows, n), np.int64),
        "probs": np.ones((b, rows, n), np.float32),
        "version": np.zeros((b, rows), np.int64),
        "epsilon": np.zeros((b, rows), np.float32),
        "reward": np.zeros((b, rows - 1), np.float32),
        "terminated": np.zeros((b, rows - 1), bool),
        "truncated": np.zeros((b, rows - 1), bool),
    }


@dataclass
class EpisodeStats:
    returns: np.ndarray  # [B] float, undiscounted episode return
    lengths: np.ndarray  # [B] int, steps per episode
    won: np.ndarray  # [B] bool

    @property
    def env_steps(self) -> int:
        return int(self.lengths.sum())


def episodes_to_batch(episodes: list[dict]) -> EpisodeBatch:
    """Pad episodes to the longest: zeros, probability 1 and a no-op-only mask after each final row.

    Each episode carries its rows' behaviour ``epsilon`` (the learner needs it: a missing key is a KeyError).
    """
    t_max = max(e["length"] for e in episodes)

    def stack(key: str, rows: int, fill) -> torch.Tensor:
        first = episodes[0][key]
        out = np.full((len(episodes), rows) + first.shape[1:], fill, dtype=first.dtype)
        for j, e in enumerate(episodes):
            out[j, : len(e[key])] = e[key]
        return torch.from_numpy(out)

    avail = stack("avail", t_max + 1, False)
    lengths = torch.tensor([e["length"] for e in episodes])
    after_end = torch.arange(t_max + 1)[None, :] > lengths[:, None]
    avail[..., 0] |= after_end[:, :, None]
    return EpisodeBatch(
        obs=stack("obs", t_max + 1, 0),
        state=stack("state", t_max + 1, 0),
        avail_actions=avail,
        actions=stack("actions", t_max + 1, 0),
        behaviour_probs=stack("probs", t_max + 1, 1),
        reward=stack("reward", t_max, 0),
        terminated=stack("terminated", t_max, False),
        truncated=stack("truncated", t_max, False),
        filled=torch.arange(t_max)[None, :] < lengths[:, None],
        epsilon=stack("epsilon", t_max + 1, 0),
        noise=torch.tensor([e.get("noise", 0) for e in episodes], dtype=torch.int64),
    )


def action_frequencies(batch: EpisodeBatch, n_actions: int) -> list[float]:
    """Share of each action among the agent-steps of a batch (DE-COMA's section 5.3 diversity analysis)."""
    taken = batch.actions[:, : batch.max_t][batch.filled.bool()]  # [steps, N]
    counts = torch.bincount(taken.reshape(-1), minlength=n_actions).double()
    return (counts / counts.sum().clamp_min(1)).tolist()


def action_names(env_name: str, n_actions: int) -> list[str]:
    """SMAC's action layout for our simulator (no-op, stop, 4 moves, one attack per enemy), else a0, a1, ..."""
    if env_name == "smac_sim" and n_actions > 6:
        return ["no-op", "stop", "north", "south", "east", "west"] + [f"attack {k}" for k in range(n_actions - 6)]
    return [f"a{k}" for k in range(n_actions)]
