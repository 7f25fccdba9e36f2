"""Battles farmed out for the run driver: test evaluations and DE fitness, and who plays them.

A *job* scores one parameter vector on N battles in one or more modes (greedy,
sampled). The driver submits jobs to a :class:`Farm` and hears of each finished one
through the ``on_done(result)`` function it gave the farm. Two farms:

* :class:`LocalFarm` (the inline trainer): plays queued jobs in this process when
  asked (``run_pending``), in submission order, so a run is deterministic for its seed;
* the learner daemon's task board (``learner/farm.py``): workers play the battles over
  the control socket and results arrive as the sockets are served.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from coma_dist.config import Config
from coma_dist.nn.actor import RNNActor, flat_parameters, load_flat_parameters
from coma_dist.train.evaluate import evaluate, play_battles, summarise_battles
from coma_dist.train.rollout import RolloutCollector


@dataclass
class BattleJob:
    kind: str  # 'eval' (scheduled test), 'final' (the final test) or 'fitness' (a DE member)
    params: np.ndarray  # the vector to play (wire order, ``flat_parameters``)
    version: int  # the policy version it was taken at
    episodes: int  # battles per mode
    seed: int
    modes: list[str]
    meta: dict = field(default_factory=dict)


@dataclass
class JobResult:
    id: str
    kind: str
    version: int
    meta: dict
    modes: dict[str, dict[str, float]]  # mode -> ``summarise_battles`` figures
    returns: np.ndarray  # every battle's return, all modes (DE's fitness is their mean)

    @property
    def env_steps(self) -> int:
        return int(sum(m["env_steps"] for m in self.modes.values()))


class Farm(Protocol):
    def submit(self, job: BattleJob) -> str:
        """Queue a job; its id (the result carries it)."""

    def run_pending(self) -> None:
        """Play what can be played now (in process), or nothing (results arrive with the sockets)."""

    def wait(self, done: Callable[[], bool]) -> bool:
        """Serve until ``done()`` or the farm gives up; ``done()`` at the end."""


class LocalFarm:
    """The inline trainer's farm: every job played in this process, in submission order.

    Test evaluations play on the trainer's own eval collector (its battles and sampling
    generator are part of the checkpoint, so a resumed run replays the same evaluations);
    fitness battles are played by :func:`play_battles`, seeded by the job.
    """

    def __init__(
        self, cfg: Config, eval_collector: RolloutCollector, device: torch.device, on_done: Callable[[JobResult], None]
    ) -> None:
        self.cfg, self.eval_collector, self.device, self.on_done = cfg, eval_collector, device, on_done
        self.queue: list[tuple[str, BattleJob]] = []
        self._ids = 0
        self.scratch: RNNActor | None = None  # the fitness battles' actor, of the live actor's shape

    def submit(self, job: BattleJob) -> str:
        self._ids += 1
        job_id = f"local-{job.kind}-{self._ids}"
        self.queue.append((job_id, job))
        return job_id

    def run_pending(self) -> None:
        """Play every queued job, and those their results queue, handing each result on as it finishes."""
        while self.queue:
            job_id, job = self.queue.pop(0)
            play = self._evaluate if job.kind in ("eval", "final") else self._fitness
            modes, returns = play(job)
            self.on_done(JobResult(job_id, job.kind, job.version, job.meta, modes, returns))

    def wait(self, done: Callable[[], bool]) -> bool:
        self.run_pending()
        return done()

    def _evaluate(self, job: BattleJob) -> tuple[dict, np.ndarray]:
        """The job's vector on the eval collector: the live actor's as it is, unless the job was taken earlier (a
        test held over a stop and played on resume), whose vector the actor plays for the test alone."""
        actor = self.eval_collector.actor
        live = flat_parameters(actor)
        vector = torch.from_numpy(np.asarray(job.params, dtype=np.float32))
        earlier = not torch.equal(live.cpu().float(), vector)
        if earlier:
            load_flat_parameters(actor, vector.to(live.dtype))
        try:
            modes = {mode: evaluate(self.eval_collector, job.episodes, greedy=mode == "greedy") for mode in job.modes}
        finally:
            if earlier:
                load_flat_parameters(actor, live)
        return modes, np.zeros(0)

    def _fitness(self, job: BattleJob) -> tuple[dict, np.ndarray]:
        if self.scratch is None:
            self.scratch = self.eval_collector.actor.blank_twin().to(self.device).eval()
        modes, returns = {}, []
        for mode in job.modes:
            stats = play_battles(
                self.cfg.env,
                self.cfg.actor,
                self.scratch,
                job.params,
                job.episodes,
                job.seed,
                mode == "greedy",
                self.device,
            )
            modes[mode] = summarise_battles(stats.returns, stats.won, stats.lengths)
            returns.append(stats.returns)
        return modes, np.concatenate(returns)
