"""The learner's bounded intake: accepted episodes waiting for a batch, and the policy-lag rule.

Memory is bounded by construction: workers send only against credit, which keeps queued
plus granted episodes within a budget (``learner/credit.py``), and the service stops
reading the episode socket while the intake holds ``capacity`` episodes (the budget plus
slack), so ZeroMQ's high-water marks push any excess back to the workers.

Policy lag of a row = the learner's version when the row is trained on minus the
version that chose its action (``coma_dist/train/lag.py``). An episode whose *oldest*
row lags more than ``max_policy_lag`` versions is dropped (and counted): every row the
learner trains on is at most that stale.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from coma_dist.train.lag import LagTally


class EpisodeIntake:
    def __init__(self, capacity: int, max_policy_lag: int | None) -> None:
        """``max_policy_lag`` None: nothing is stale (an off-policy learner learns from every episode)."""
        self.capacity, self.max_policy_lag = capacity, max_policy_lag
        self.queue: deque[dict] = deque()
        self.lags = LagTally()
        self.last_oldest_lags = np.zeros(0, np.int64)  # per episode of the last batch taken
        self.dropped_stale = 0

    def __len__(self) -> int:
        return len(self.queue)

    @property
    def full(self) -> bool:
        return len(self.queue) >= self.capacity

    def add(self, episodes: list[dict]) -> None:
        """Accept episodes (already validated); the socket side keeps the total near ``capacity``."""
        self.queue.extend(episodes)

    def drop_stale(self, version: int) -> list[dict]:
        """Remove and return queued episodes whose oldest row lags more than ``max_policy_lag``."""
        if self.max_policy_lag is None:
            return []
        fresh, stale = deque(), []
        for e in self.queue:
            (stale if version - int(e["version"].min()) > self.max_policy_lag else fresh).append(e)
        self.queue = fresh
        self.dropped_stale += len(stale)
        return stale

    def take(self, k: int, version: int) -> list[dict] | None:
        """The oldest ``k`` fresh episodes for an update at ``version``, or None while fewer wait."""
        self.drop_stale(version)
        if len(self.queue) < k:
            return None
        batch = [self.queue.popleft() for _ in range(k)]
        self.last_oldest_lags = self.lags.add(batch, version)
        return batch

    def state_dict(self) -> dict:
        import torch

        return {
            "queue": [
                {k: (torch.from_numpy(np.array(v)) if isinstance(v, np.ndarray) else v) for k, v in e.items()}
                for e in self.queue
            ],
            "lags": self.lags.state_dict(),
            "dropped_stale": self.dropped_stale,
        }

    def load_state_dict(self, sd: dict) -> None:
        self.queue = deque({k: (v.numpy() if hasattr(v, "numpy") else v) for k, v in e.items()} for e in sd["queue"])
        self.lags.load_state_dict(sd["lags"])
        self.dropped_stale = int(sd["dropped_stale"])
