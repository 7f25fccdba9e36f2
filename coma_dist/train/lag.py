"""Policy-lag tallies, the same for the inline trainer and the learner daemon.

Row lag (Sample Factory's definition): the learner's version when a row is trained on
minus the version that chose the row's action. A streaming collector with more
battles than episodes per update has row lag even in one process: an episode's first
rows were chosen a few updates before its last. Send lag: the same for the episode's
*last* row, i.e. what queues and the network add after the episode ended.
"""

from __future__ import annotations

import numpy as np

LAG_BINS = 65  # the last bin collects every lag >= 64


def lag_quantile(counts: np.ndarray, q: float) -> float:
    """The q-quantile of a lag histogram (index = lag); NaN before any row."""
    total = counts.sum()
    if total == 0:
        return float("nan")
    return float(np.searchsorted(np.cumsum(counts), q * total, side="left"))


class LagTally:
    def __init__(self) -> None:
        self.rows = np.zeros(LAG_BINS, np.int64)
        self.sends = np.zeros(LAG_BINS, np.int64)

    def add(self, episodes: list[dict], version: int) -> np.ndarray:
        """Tally the episodes of one update at ``version``; returns each episode's oldest-row lag."""
        oldest = np.empty(len(episodes), np.int64)
        for j, e in enumerate(episodes):
            lag = np.minimum(version - np.asarray(e["version"][:-1] if e["length"] else e["version"]), LAG_BINS - 1)
            self.rows += np.bincount(lag, minlength=LAG_BINS)
            self.sends[min(version - int(e["version"][-1]), LAG_BINS - 1)] += 1
            oldest[j] = version - int(np.min(e["version"]))
        return oldest

    def summary(self) -> dict:
        last = int(np.flatnonzero(self.rows).max()) + 1 if self.rows.any() else 0
        return {
            "policy_lag_p50": lag_quantile(self.rows, 0.5),
            "policy_lag_p95": lag_quantile(self.rows, 0.95),
            "policy_lag_max": lag_quantile(self.rows, 1.0),
            "policy_lag_mean": float((np.arange(LAG_BINS) * self.rows).sum() / max(self.rows.sum(), 1)),
            "send_lag_p50": lag_quantile(self.sends, 0.5),
            "send_lag_max": lag_quantile(self.sends, 1.0),
            "lag_counts": self.rows[:last].tolist(),
        }

    def state_dict(self) -> dict:
        import torch

        return {"rows": torch.from_numpy(self.rows.copy()), "sends": torch.from_numpy(self.sends.copy())}

    def load_state_dict(self, sd: dict) -> None:
        self.rows, self.sends = sd["rows"].numpy().copy(), sd["sends"].numpy().copy()
