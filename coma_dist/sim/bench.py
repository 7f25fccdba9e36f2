"""Timing and playing the simulator on its own, no learner: the loops behind ``coma sim bench|play`` and bench/.

:func:`time_steps` is the one timing loop shared by ``coma sim bench`` and ``bench/sim_speed.py``
(with :func:`random_valid_chooser` for its actions); :func:`play_episodes` counts wins, returns and
lengths of a policy's battles for ``coma sim play``, ``bench/sc2_agents.py`` and ``bench/coma_table1.py``.
A library module, so the benchmarks need not import the command line's parser.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FEATURE_PHASES = ("obs", "state", "avail")


# -- timing -----------------------------------------------------------------------------------------


@dataclass
class StepTiming:
    """Seconds spent over ``steps`` batched steps; ``phases`` covers only the timed env work."""

    map_name: str
    n_envs: int
    n_agents: int
    steps: int
    phases: dict[str, float]  # engine phases, 'step_other' (step overhead), obs, state, avail
    policy_s: float  # choosing actions (excluded from the rates)
    reset_s: float  # reset(env_mask=done) of finished battles (excluded from the rates)
    episodes: int  # battles that finished during the timed steps
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def env_s(self) -> float:
        return sum(self.phases.values())

    @property
    def env_steps_per_s(self) -> float:
        return self.n_envs * self.steps / max(self.env_s, 1e-12)

    @property
    def agent_steps_per_s(self) -> float:
        return self.env_steps_per_s * self.n_agents

    @property
    def step_us(self) -> float:
        """Microseconds per batched step (all B battles)."""
        return 1e6 * self.env_s / max(self.steps, 1)

    def phase_pct(self) -> dict[str, float]:
        total = max(self.env_s, 1e-12)
        return {k: 100.0 * v / total for k, v in self.phases.items()}

    def as_dict(self) -> dict[str, Any]:
        return {
            "map": self.map_name,
            "n_envs": self.n_envs,
            "n_agents": self.n_agents,
            "steps": self.steps,
            "env_steps_per_s": self.env_steps_per_s,
            "agent_steps_per_s": self.agent_steps_per_s,
            "step_us": self.step_us,
            "env_s": self.env_s,
            "policy_s": self.policy_s,
            "reset_s": self.reset_s,
            "episodes": self.episodes,
            "phases_s": dict(self.phases),
            "phases_pct": self.phase_pct(),
            **self.extra,
        }


def time_steps(sim: Any, choose: Callable[[np.ndarray], np.ndarray], steps: int, warmup: int = 3) -> StepTiming:
    """Time ``steps`` batched steps of ``sim``, split by phase.

    ``choose(avail) -> actions [B, n_agents]`` gets the availability mask built (and timed) after
    the previous step, so a rollout's real feature work is measured once per step and the
    policy's own time is reported apart. Finished battles are restarted with
    ``reset(env_mask=done)`` as a rollout would, timed apart as well.
    """
    clock = time.perf_counter
    phases = dict.fromkeys((*sim.PHASES, "step_other", *FEATURE_PHASES), 0.0)
    totals = {"policy": 0.0, "reset": 0.0, "episodes": 0}
    sim.reset()
    avail = sim.get_avail_actions()

    def one_step(record: bool) -> None:
        nonlocal avail
        engine: dict[str, float] = {}
        t0 = clock()
        actions = choose(avail)
        t1 = clock()
        sim.step(actions, timings=engine)
        t2 = clock()
        done = np.asarray(sim.state.done).copy()
        if done.any():
            sim.reset(env_mask=done)
        t3 = clock()
        sim.get_obs()
        t4 = clock()
        sim.get_state()
        t5 = clock()
        avail = sim.get_avail_actions()
        t6 = clock()
        if not record:
            return
        for name, seconds in engine.items():
            phases[name] = phases.get(name, 0.0) + seconds
        phases["step_other"] += (t2 - t1) - sum(engine.values())
        phases["obs"] += t4 - t3
        phases["state"] += t5 - t4
        phases["avail"] += t6 - t5
        totals["policy"] += t1 - t0
        totals["reset"] += t3 - t2
        totals["episodes"] += int(done.sum())

    for _ in range(warmup):
        one_step(record=False)
    for _ in range(steps):
        one_step(record=True)
    phases["step_other"] = max(phases["step_other"], 0.0)
    return StepTiming(
        map_name=str(getattr(sim.scenario, "name", "")),
        n_envs=int(sim.n_envs),
        n_agents=int(sim.n_agents),
        steps=steps,
        phases=phases,
        policy_s=totals["policy"],
        reset_s=totals["reset"],
        episodes=int(totals["episodes"]),
    )


def random_valid_chooser(seed: int = 0) -> Callable[[np.ndarray], np.ndarray]:
    """Uniform random available actions from a mask, cheap enough not to dominate a benchmark."""
    rng = np.random.default_rng(seed)

    def choose(avail: np.ndarray) -> np.ndarray:
        scores = rng.random(avail.shape, dtype=np.float32) + avail  # available actions score in [1, 2)
        return scores.argmax(axis=-1).astype(np.int64)

    return choose


# -- playing ----------------------------------------------------------------------------------------


def play_episodes(sim: Any, policy: Callable[[Any], np.ndarray], episodes: int) -> dict[str, float]:
    """Run ceil(episodes / B) rounds of B battles and count exactly ``episodes`` of them."""
    wins: list[np.ndarray] = []
    returns: list[np.ndarray] = []
    lengths: list[np.ndarray] = []
    max_steps = int(sim.episode_limit) + 5  # a battle that outlives its limit is an engine bug
    for _ in range(math.ceil(episodes / sim.n_envs)):
        sim.reset()
        ret = np.zeros(sim.n_envs, np.float64)
        length = np.zeros(sim.n_envs, np.int64)
        won = np.zeros(sim.n_envs, bool)
        for _ in range(max_steps):
            if np.all(sim.state.done):
                break
            result = sim.step(policy(sim))
            ret += np.where(result.active, result.reward, 0.0)
            length += np.asarray(result.active, np.int64)
            won |= np.asarray(result.battle_won, bool) & np.asarray(result.active, bool)
        else:
            raise RuntimeError(f"battles still running after {max_steps} steps (episode limit ignored?)")
        wins.append(won)
        returns.append(ret)
        lengths.append(length)
    won_all, ret_all, len_all = (np.concatenate(x)[:episodes] for x in (wins, returns, lengths))
    return {
        "episodes": episodes,
        "win_rate": float(won_all.mean()),
        "mean_return": float(ret_all.mean()),
        "mean_length": float(len_all.mean()),
    }
