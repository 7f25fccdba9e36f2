"""QTRAN's joint networks (Son et al. 2019): the joint action-value Q_jt(s, u) and the state value V_jt(s).

Q_jt is pymarl's ``qtran_paper`` architecture ("small" size): every agent's GRU state h^a and
action one-hot u^a go through a shared two-layer encoder e(h^a, u^a) (width H + A), the
encodings are summed over agents, and [s || sum_a e(h^a, u^a)] goes through a three-layer MLP
of ``embed`` units to one number. V_jt(s) is a three-layer MLP of the state. The sum makes
Q_jt invariant to the order of the agents (the agent id is in h^a through the agent's input).

``counterfactual`` is QTRAN-alt's view of the same network: for every agent a and each of its
actions u, Q_jt(s, (u, u^{-a})) with the other agents' actions fixed, [..., N, A] in one pass
(the sum of encodings with agent a's term swapped, like COMA's critic giving Q for each of an
agent's actions). It equals ``forward`` at the swapped joint actions up to float rounding.

All methods work on any leading dims: [B, T, ...] in the learner.
"""

from __future__ import annotations

import torch
from torch import nn


def _mlp(n_in: int, width: int) -> nn.Module:
    return nn.Sequential(nn.Linear(n_in, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU(), nn.Linear(width, 1))


class QTranJoint(nn.Module):
    def __init__(self, n_agents: int, n_actions: int, state_dim: int, hidden_dim: int, embed: int) -> None:
        super().__init__()
        self.n_agents, self.n_actions = n_agents, n_actions
        enc = hidden_dim + n_actions
        self.action_encoding = nn.Sequential(nn.Linear(enc, enc), nn.ReLU(), nn.Linear(enc, enc))
        self.q = _mlp(state_dim + enc, embed)
        self.v = _mlp(state_dim, embed)

    def encode(self, hidden: torch.Tensor, actions_onehot: torch.Tensor) -> torch.Tensor:
        """e(h^a, u^a): hidden [..., H], actions_onehot [..., A] -> [..., H + A]."""
        return self.action_encoding(torch.cat([hidden, actions_onehot.to(hidden.dtype)], dim=-1))

    def forward(self, state: torch.Tensor, hidden: torch.Tensor, actions_onehot: torch.Tensor) -> torch.Tensor:
        """Q_jt(s, u): state [..., S], hidden [..., N, H], actions_onehot [..., N, A] -> [..., 1]."""
        total = self.encode(hidden, actions_onehot).sum(dim=-2)
        return self.q(torch.cat([state, total], dim=-1))

    def value(self, state: torch.Tensor) -> torch.Tensor:
        """V_jt(s): state [..., S] -> [..., 1]."""
        return self.v(state)

    def counterfactual(self, state: torch.Tensor, hidden: torch.Tensor, actions_onehot: torch.Tensor) -> torch.Tensor:
        """[..., N, A]: entry (a, u) is Q_jt(s, (u, u^{-a})), agent a's action replaced by u, the others' kept."""
        n, n_act = self.n_agents, self.n_actions
        own = self.encode(hidden, actions_onehot)  # [..., N, D]
        others = own.sum(dim=-2, keepdim=True) - own  # [..., N, D]: sum over the other agents
        every = torch.eye(n_act, dtype=hidden.dtype, device=hidden.device).expand(*hidden.shape[:-1], n_act, n_act)
        swapped = others.unsqueeze(-2) + self.encode(hidden.unsqueeze(-2).expand(*hidden.shape[:-1], n_act, -1), every)
        s = state.unsqueeze(-2).unsqueeze(-2).expand(*state.shape[:-1], n, n_act, state.shape[-1])
        return self.q(torch.cat([s, swapped], dim=-1)).squeeze(-1)
