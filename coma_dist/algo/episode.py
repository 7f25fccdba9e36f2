"""The episode batch: the one data contract between rollouts and learners.

Layout follows pymarl's [batch, time, agents, ...] with an explicit ``filled``
mask. Row t < T holds the step taken at time t; the extra row T+1 holds the
observation, state and availability after the last step, so a time-out can be
bootstrapped. ``actions`` has T+1 rows too: for an episode that ended at step L
(rows 0..L-1 filled) row L holds a *bootstrap action* sampled from the behaviour
policy at the final observation but never executed; it gives the target critic
Q(s_L, u_L) for a truncated episode. Rows after an episode's end are padding:
zeros, with ``filled`` False.

``epsilon`` is the exploration floor the behaviour policy used on each row (workers
tag every row, and an episode can span a schedule change). The learner's pi uses it,
so log pi of the current actor equals the behaviour's when the parameters agree; it
is required, so a batch without it fails loudly instead of falling back to a schedule.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class EpisodeBatch:
    obs: torch.Tensor  # [B, T+1, N, obs_dim] float32
    state: torch.Tensor  # [B, T+1, state_dim] float32
    avail_actions: torch.Tensor  # [B, T+1, N, A] bool
    actions: torch.Tensor  # [B, T+1, N] int64; row L of an episode of length L is the bootstrap action
    behaviour_probs: torch.Tensor  # [B, T+1, N] float32, probability the behaviour policy gave actions
    reward: torch.Tensor  # [B, T] float32
    terminated: torch.Tensor  # [B, T] bool, true terminal (win/loss/draw) at this step
    truncated: torch.Tensor  # [B, T] bool, the episode hit its time limit at this step
    filled: torch.Tensor  # [B, T] bool, this row is a real step (False: padding)
    epsilon: torch.Tensor  # [B, T+1] float32, the behaviour policy's epsilon floor on each row
    noise: torch.Tensor | None = None  # [B] int64, MAVEN's latent z of each episode (zeros without one)
    policy_version: int = 0  # learner version of the actor that produced the data

    def __post_init__(self) -> None:
        if self.noise is None:
            self.noise = torch.zeros(self.reward.shape[0], dtype=torch.int64, device=self.reward.device)
        want = tuple(self.actions.shape[:2])
        if not isinstance(self.epsilon, torch.Tensor) or tuple(self.epsilon.shape) != want:
            got = tuple(self.epsilon.shape) if isinstance(self.epsilon, torch.Tensor) else type(self.epsilon).__name__
            raise ValueError(f"EpisodeBatch.epsilon must be a [B, T+1] = {list(want)} tensor, got {got}")

    @property
    def batch_size(self) -> int:
        return self.reward.shape[0]

    @property
    def max_t(self) -> int:
        """T, the number of step rows (the tensors with a +1 row have T+1)."""
        return self.reward.shape[1]

    @property
    def n_agents(self) -> int:
        return self.obs.shape[2]

    def to(self, device: torch.device | str) -> EpisodeBatch:
        moved = {
            f.name: (
                getattr(self, f.name).to(device)
                if isinstance(getattr(self, f.name), torch.Tensor)
                else getattr(self, f.name)
            )
            for f in fields(self)
        }
        return EpisodeBatch(**moved)
