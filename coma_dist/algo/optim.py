"""The optimiser every learner builds from ``learner.optimizer`` (one place, so an option means the same everywhere)."""

from __future__ import annotations

import torch


def make_optimizer(params, lr: float, cfg) -> torch.optim.Optimizer:
    """RMSprop (pymarl's, with ``optim_alpha`` / ``optim_eps``) or Adam (EPyMARL's value learners') at ``lr``."""
    if cfg.optimizer == "rmsprop":
        return torch.optim.RMSprop(params, lr=lr, alpha=cfg.optim_alpha, eps=cfg.optim_eps, foreach=True)
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=lr, eps=cfg.optim_eps, foreach=True)
    raise ValueError(f"optimizer must be 'rmsprop' or 'adam', got {cfg.optimizer!r}")
