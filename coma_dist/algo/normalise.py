"""Running mean / std for optional reward standardisation (epymarl's ``RunningMeanStd``).

Parallel-moments (Chan et al.) update over every value seen, starting from a tiny
count so the first batch dominates; r <- (r - mu) / sqrt(var + eps).
"""

from __future__ import annotations

import torch


class RunningMeanStd:
    def __init__(self, epsilon: float = 1e-4, shape: tuple[int, ...] = ()) -> None:
        self.mean = torch.zeros(shape, dtype=torch.float64)
        self.var = torch.ones(shape, dtype=torch.float64)
        self.count = float(epsilon)

    def update(self, x: torch.Tensor) -> None:
        """x [M, *shape]: merge the batch's moments into the running ones."""
        x = x.detach().to(torch.float64).cpu()
        if x.shape[0] == 0:
            return
        b_mean, b_var, b_count = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        m2 = self.var * self.count + b_var * b_count + delta.pow(2) * self.count * b_count / total
        self.mean = self.mean + delta * b_count / total
        self.var = m2 / total
        self.count = total

    def normalise(self, x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
        mean = self.mean.to(x.device, x.dtype)
        std = torch.sqrt(self.var + eps).to(x.device, x.dtype)
        return (x - mean) / std

    def state_dict(self) -> dict:
        return {"mean": self.mean.clone(), "var": self.var.clone(), "count": self.count}

    def load_state_dict(self, sd: dict) -> None:
        self.mean = sd["mean"].clone().to(torch.float64)
        self.var = sd["var"].clone().to(torch.float64)
        self.count = float(sd["count"])
