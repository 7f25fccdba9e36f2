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


@torch.no_grad()
def soft_update(target: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    """theta^- <- (1 - tau) theta^- + tau theta (Polyak), parameter by parameter."""
    for tp, p in zip(target.parameters(), online.parameters(), strict=True):
        tp.lerp_(p, tau)
