"""Exploration schedules: the bounded-softmax epsilon floor, annealed linearly.

The COMA paper anneals 0.5 -> 0.02 over 750 training episodes; pymarl anneals over
env steps. ``cfg.exploration.epsilon_anneal_unit`` picks which counter drives it.
"""

from __future__ import annotations

from dataclasses import dataclass

from coma_dist.config import ExplorationConfig


@dataclass(frozen=True)
class LinearSchedule:
    start: float
    finish: float
    duration: int

    def value(self, t: float) -> float:
        """start at t <= 0, finish at t >= duration, linear in between."""
        if self.duration <= 0:
            return self.finish
        frac = min(max(t / self.duration, 0.0), 1.0)
        return self.start + frac * (self.finish - self.start)


def epsilon_at(cfg: ExplorationConfig, t_env: int, episodes: int) -> float:
    """Epsilon for the behaviour policy and the learner's pi at this point of training."""
    if cfg.epsilon_anneal_unit == "episodes":
        t = episodes
    elif cfg.epsilon_anneal_unit == "steps":
        t = t_env
    else:
        raise ValueError(f"epsilon_anneal_unit must be 'episodes' or 'steps', got {cfg.epsilon_anneal_unit!r}")
    return LinearSchedule(cfg.epsilon_start, cfg.epsilon_finish, cfg.epsilon_anneal_time).value(t)
