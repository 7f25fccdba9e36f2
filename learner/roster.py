"""Which workers are alive (Paranoid-Pirate liveness on a monotonic clock); each record also holds its credit.

Any message from a worker refreshes it; a worker silent for ``liveness`` heartbeat
intervals (``JOIN_GRACE_S`` between its welcome and its first message) is declared
dead (its evaluation task goes back to the queue). A worker that comes back must say
hello again, and gets the current parameters then.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

JOIN_GRACE_S = 30.0


@dataclass
class WorkerEntry:
    identity: bytes  # the DEALER's routing id
    name: str
    envs: int
    joined: float
    last_seen: float
    task: str | None = None  # the evaluation task it is running
    credit: int = 0  # episodes it may still send (granted, not yet received)
    tasks_done: int = 0
    index: int = -1  # handed out at hello, unique within a learner session
    seed: int = 0  # the seed its battles and sampling use (from --seed, or derived from the index)
    explicit_seed: bool = False  # the worker chose it (--seed) rather than taking the learner's
    last_sent: float = 0.0  # when its last episodes message arrived (or it joined)
    last_grant: float = 0.0  # when it was last granted credit
    grace: int = 0  # revoked credit it may still have spent in flight (accepted once)
    probation: bool = False  # credit revoked: one message at a time until it sends again
    stats: dict = field(default_factory=dict)  # its latest heartbeat's counters (cpu_s, env_cpu_s, env_steps)
    settled: bool = False  # heard from since its welcome (until then it may be building its env)
    host: str = ""  # what its hello said: with the name and pid, which process it is
    pid: int = 0


class Roster:
    def __init__(self, heartbeat_s: float, liveness: int, clock=time.monotonic, task_timeout_s: float = 0.0) -> None:
        self.timeout_s = heartbeat_s * liveness
        # a worker playing an evaluation task sends no heartbeat until it is done: the task's timeout applies
        self.busy_timeout_s = max(self.timeout_s, task_timeout_s)
        self.clock = clock
        self.workers: dict[bytes, WorkerEntry] = {}

    def __len__(self) -> int:
        return len(self.workers)

    def join(self, identity: bytes, name: str, envs: int, host: str = "", pid: int = 0) -> WorkerEntry:
        now = self.clock()
        entry = WorkerEntry(identity, name, envs, joined=now, last_seen=now, last_sent=now, host=host, pid=pid)
        self.workers[identity] = entry
        return entry

    def seen(self, identity: bytes) -> WorkerEntry | None:
        entry = self.workers.get(identity)
        if entry is not None:
            entry.last_seen = self.clock()
            entry.settled = True
        return entry

    def same_process(self, name: str, host: str, pid: int) -> list[WorkerEntry]:
        """Live entries whose hello named this worker, host and pid: one process's earlier connections."""
        return [w for w in self.workers.values() if (w.name, w.host, w.pid) == (name, host, pid)]

    def leave(self, identity: bytes) -> WorkerEntry | None:
        return self.workers.pop(identity, None)

    def expire(self) -> list[WorkerEntry]:
        """Remove and return the workers that have been silent too long."""
        now = self.clock()
        dead = [w for w in self.workers.values() if now - w.last_seen > self._timeout(w)]
        for w in dead:
            del self.workers[w.identity]
        return dead

    def _timeout(self, w: WorkerEntry) -> float:
        if w.task is not None:
            return self.busy_timeout_s
        # a worker builds its battles after the welcome (compiled kernels load, a game starts): a first silence
        # that long is not a death
        return self.timeout_s if w.settled else max(self.timeout_s, JOIN_GRACE_S)

    def by_sender(self, sender: str) -> WorkerEntry | None:
        """The worker whose routing id is ``sender`` (episodes carry it in their header)."""
        return self.workers.get(sender.encode())

    def idle(self) -> list[WorkerEntry]:
        """Workers without a task, those that have done the fewest first (spreads the tasks)."""
        return sorted((w for w in self.workers.values() if w.task is None), key=lambda w: (w.tasks_done, w.joined))
