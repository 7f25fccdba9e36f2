"""Evaluation work farmed out to workers: jobs split into tasks, re-sent when lost, results checked.

A *job* scores one parameter vector on N battles (a test evaluation, or later a DE
member's fitness). It is split into tasks of at most ``chunk`` battles; task i of a
job with seed s plays battles seeded s + i*chunk ..., so a job's battles are the
same whichever workers play them and however it is split. A task not answered within
``timeout_s``, or whose worker died, goes back to the queue; a result for an unknown,
already-finished or re-assigned task is counted as late and ignored, so a lost task
never stalls training and a duplicate never counts twice.
"""

from __future__ import annotations

import itertools
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from coma_dist.train.evaluate import summarise_battles


@dataclass
class Task:
    id: str
    job: str
    mode: str  # 'greedy' or 'sampled'
    episodes: int
    seed: int
    assigned_to: bytes | None = None
    sent_at: float = 0.0


@dataclass
class Job:
    id: str
    kind: str  # 'eval', 'final' (or a DE generation)
    version: int
    params: np.ndarray
    meta: dict
    tasks: list[str]
    results: dict[str, dict] = field(default_factory=dict)

    @property
    def done(self) -> bool:
        return len(self.results) == len(self.tasks)


class TaskBoard:
    def __init__(self, timeout_s: float, chunk: int = 32, clock=time.monotonic) -> None:
        self.timeout_s, self.chunk, self.clock = timeout_s, chunk, clock
        self.jobs: dict[str, Job] = {}
        self.tasks: dict[str, Task] = {}
        self.pending: deque[str] = deque()
        self._ids = itertools.count()

    def submit(
        self,
        kind: str,
        params: np.ndarray,
        version: int,
        episodes: int,
        seed: int,
        modes: list[str],
        meta: dict | None = None,
    ) -> Job:
        job_id = f"{kind}-{next(self._ids)}"
        ids = []
        for mode in modes:
            for i, start in enumerate(range(0, episodes, self.chunk)):
                task = Task(f"{job_id}.{mode}.{i}", job_id, mode, min(self.chunk, episodes - start), seed + start)
                self.tasks[task.id] = task
                self.pending.append(task.id)
                ids.append(task.id)
        job = Job(job_id, kind, version, np.ascontiguousarray(params, np.float32), dict(meta or {}), ids)
        self.jobs[job_id] = job
        return job

    def next_pending(self) -> Task | None:
        while self.pending:
            task = self.tasks.get(self.pending.popleft())
            if task is not None and task.assigned_to is None:
                return task
        return None

    def assigned(self, task: Task, identity: bytes) -> None:
        task.assigned_to, task.sent_at = identity, self.clock()

    def requeue(self, task_id: str) -> None:
        task = self.tasks.get(task_id)
        if task is not None:
            task.assigned_to = None
            self.pending.appendleft(task_id)

    def expired(self) -> list[Task]:
        """Tasks out longer than the timeout; they go back to the queue (and are returned)."""
        now = self.clock()
        late = [t for t in self.tasks.values() if t.assigned_to is not None and now - t.sent_at > self.timeout_s]
        for task in reversed(late):  # requeue puts each at the front: keep their order
            self.requeue(task.id)
        return late

    def complete(self, task_id: str, identity: bytes, result: dict) -> tuple[str, Job | None]:
        """('late', None) | ('ok', None) | ('ok', job) when this result finished its job."""
        task = self.tasks.get(task_id)
        if task is None or task.assigned_to != identity:
            return "late", None
        n = task.episodes
        if any(np.shape(result[k]) != (n,) for k in ("returns", "won", "lengths")):
            return "shape", None
        if not np.isfinite(result["returns"]).all():
            return "values", None
        del self.tasks[task_id]
        job = self.jobs[task.job]
        job.results[task_id] = {"mode": task.mode, **{k: np.array(v) for k, v in result.items()}}
        if job.done:
            del self.jobs[job.id]
            return "ok", job
        return "ok", None


def summarise_job(job: Job) -> dict[str, dict[str, float]]:
    """Per mode: win rate, mean return, mean length, battles and env steps over all of the job's tasks."""
    out: dict[str, dict[str, float]] = {}
    for mode in sorted({r["mode"] for r in job.results.values()}):
        parts = [r for r in job.results.values() if r["mode"] == mode]
        out[mode] = summarise_battles(*(np.concatenate([r[k] for r in parts]) for k in ("returns", "won", "lengths")))
    return out
