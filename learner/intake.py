"""The learner's bounded intake: accepted episodes waiting for a batch, and the policy-lag rule.

Memory is bounded by construction: the service stops reading the episode socket
while the intake holds ``capacity`` episodes, so ZeroMQ's high-water marks push the
wait back to the workers (their PUSH blocks and they stop stepping).

Policy lag of a row = the learner's version when the row is trained on minus the
version that chose its action. An episode whose *oldest* row lags more than
``max_policy_lag`` versions is dropped (and counted): every row the learner trains on
is at most that stale. Row lags are tallied in ``lag_counts`` (index = lag) for the
benchmark and the Prometheus histogram gets one observation per episode (its oldest row).
"""

from __future__ import annotations

from collections import deque

import numpy as np

LAG_BINS = 65  # lag_counts[-1] collects every lag >= 64


class EpisodeIntake:
    def __init__(self, capacity: int, max_policy_lag: int) -> None:
        self.capacity, self.max_policy_lag = capacity, max_policy_lag
        self.queue: deque[dict] = deque()
        self.lag_counts = np.zeros(LAG_BINS, np.int64)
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
        for e in batch:
            lag = np.minimum(version - e["version"], LAG_BINS - 1)
            self.lag_counts += np.bincount(lag, minlength=LAG_BINS)
        return batch

    def lag_quantile(self, q: float) -> float:
        """A quantile of the row lags trained on so far (NaN before the first batch)."""
        total = self.lag_counts.sum()
        if total == 0:
            return float("nan")
        return float(np.searchsorted(np.cumsum(self.lag_counts), q * total, side="left"))

    def state_dict(self) -> dict:
        import torch

        return {"queue": [{k: (torch.from_numpy(np.array(v)) if isinstance(v, np.ndarray) else v)
                           for k, v in e.items()} for e in self.queue],
                "lag_counts": torch.from_numpy(self.lag_counts.copy()), "dropped_stale": self.dropped_stale}

    def load_state_dict(self, sd: dict) -> None:
        self.queue = deque({k: (v.numpy() if hasattr(v, "numpy") else v) for k, v in e.items()} for e in sd["queue"])
        self.lag_counts = sd["lag_counts"].numpy().copy()
        self.dropped_stale = int(sd["dropped_stale"])
