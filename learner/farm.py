"""The learner daemon's farm: the run driver's jobs played by the workers through the task board.

``submit`` puts a job on the control plane's task board (``learner/tasks.py`` splits
it into tasks, re-sends lost ones and checks results); the plane reports a finished
job to :meth:`TaskFarm.finished`, which hands the driver a ``JobResult``. Nothing is
played here, so ``run_pending`` does nothing; ``wait`` serves the control socket until
the final test is in.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

import numpy as np
from coma_dist.learner.tasks import Job, TaskBoard, summarise_job

from coma_dist.train.farm import BattleJob, JobResult


class FarmHost(Protocol):
    """What the farm needs of the daemon while it waits for the final test."""

    stopping: bool

    def serve_control(self, timeout_ms: int) -> None: ...

    def live_workers(self) -> int: ...


class TaskFarm:
    def __init__(self, tasks: TaskBoard, host: FarmHost, timeout_s: float, say: Callable[[str], None]) -> None:
        self.tasks, self.host, self.timeout_s, self.say = tasks, host, timeout_s, say
        self.on_done: Callable[[JobResult], None] = lambda result: None  # the driver's ``job_done``

    def submit(self, job: BattleJob) -> str:
        return self.tasks.submit(job.kind, job.params, job.version, job.episodes, job.seed, job.modes, job.meta).id

    def run_pending(self) -> None:
        """Nothing to play here: results arrive as the sockets are served."""

    def finished(self, job: Job) -> None:
        """The control plane's word that every task of ``job`` is in."""
        returns = np.concatenate([r["returns"] for r in job.results.values()]) if job.results else np.zeros(0)
        self.on_done(JobResult(job.id, job.kind, job.version, job.meta, summarise_job(job), returns))

    def wait(self, done: Callable[[], bool]) -> bool:
        """Serve the control socket until ``done()``, a stop, or twice the task timeout (tasks are re-sent once)."""
        deadline = time.monotonic() + 2 * self.timeout_s
        warned = False
        while not done() and time.monotonic() < deadline and not self.host.stopping:
            self.host.serve_control(50)
            if not self.host.live_workers() and not warned and time.monotonic() > deadline - self.timeout_s:
                self.say("final evaluation: waiting for a worker")
                warned = True
        if done():
            return True
        if self.host.stopping:
            self.say("stopped during the final evaluation; resume to run it")
        else:
            self.say(
                "final evaluation did not complete (no worker answered); the run is marked interrupted: "
                "resume it with workers to finish"
            )
        return False
