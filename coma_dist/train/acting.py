"""One decentralised acting step of the shared actor for B battles x N agents at once."""

from __future__ import annotations

import torch

from coma_dist.algo.action_selection import greedy_actions, masked_policy, sample_actions
from coma_dist.config import ActorConfig
from coma_dist.nn.actor import RNNActor
from coma_dist.nn.inputs import build_actor_inputs


def act(actor: RNNActor, actor_cfg: ActorConfig, obs: torch.Tensor, avail: torch.Tensor,
        last_onehot: torch.Tensor, hidden: torch.Tensor, epsilon: float, generator: torch.Generator | None,
        greedy: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """obs [B, N, O], avail [B, N, A], last_onehot [B, N, A], hidden [B*N, H]
    -> (actions [B, N], probability of each chosen action [B, N], new hidden [B*N, H])."""
    b, n, a = avail.shape
    inputs = build_actor_inputs(obs, last_onehot, n, actor_cfg).reshape(b * n, -1)
    logits, hidden = actor(inputs, hidden)
    probs = masked_policy(logits.reshape(b, n, a), avail, epsilon)
    actions = greedy_actions(probs, avail) if greedy else sample_actions(probs, generator)
    return actions, probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1), hidden
