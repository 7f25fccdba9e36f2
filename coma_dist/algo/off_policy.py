"""Truncated importance weights for the policy lag of asynchronous workers (IMPALA's rho-bar).

A worker's episode was chosen by a policy mu that is a few versions older than the
pi being trained. The per-agent ratio rho = pi(u^a | tau^a) / mu(u^a | tau^a), from the
behaviour probabilities the worker recorded (after its epsilon floor), reweights each
agent's policy-gradient term; truncating at rho_bar (1 by default, as V-trace) bounds
the variance a stale, unlikely action could add. Per-agent ratios, not the joint
product: each agent's COMA term already conditions on the other agents' actions.
"""

from __future__ import annotations

import torch


def importance_ratios(pi_taken: torch.Tensor, behaviour_taken: torch.Tensor) -> torch.Tensor:
    """pi_taken, behaviour_taken [B, T, N] (probabilities of the actions taken) -> rho [B, T, N]."""
    return pi_taken / behaviour_taken.clamp_min(1e-8)


def truncated_importance_weights(
    pi_taken: torch.Tensor, behaviour_taken: torch.Tensor, rho_bar: float = 1.0
) -> torch.Tensor:
    """min(rho_bar, pi / mu) [B, T, N], without gradient."""
    return importance_ratios(pi_taken.detach(), behaviour_taken).clamp(max=rho_bar)
