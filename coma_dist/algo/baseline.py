"""COMA's counterfactual baseline and advantage (Foerster et al. 2018, eq. 4).

b^a(s, u^{-a}) = sum_{u'} pi^a(u' | tau^a) Q(s, (u^{-a}, u')): the critic returns all
|U| values of agent a in one pass (its own action block is zeroed in the input), so
the baseline is one dot product. Because b does not depend on u^a, its expected
policy-gradient contribution is zero and the advantage stays unbiased.
"""

from __future__ import annotations

import torch


def counterfactual_baseline(q_all: torch.Tensor, pi: torch.Tensor) -> torch.Tensor:
    """q_all [..., A], pi [..., A] -> b [...] = sum_u pi(u) Q(u)."""
    return (pi * q_all).sum(dim=-1)


def coma_advantages(q_all: torch.Tensor, pi: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """q_all [..., A], pi [..., A], actions [...] int -> A [...] = Q(u_taken) - b, detached."""
    q_taken = q_all.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    return (q_taken - counterfactual_baseline(q_all, pi)).detach()
