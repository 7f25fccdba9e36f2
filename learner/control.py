"""The learner's control plane: hello, heartbeats, credit, worker seeds and evaluation tasks, without sockets.

The socket loop (``learner/service.py``) hands every decoded control message to
:meth:`ControlPlane.on_message` and calls :meth:`ControlPlane.housekeeping` once per
loop; the plane answers through the ``send(identity, message) -> bool`` function it was
given (a ROUTER socket in the service, a list in the tests). It owns the roster
(liveness), the credit rule (``learner/credit.py``), the task board (``learner/tasks.py``)
and the worker seeds; it never touches training.

Worker seeds. A worker that did not choose a seed (``--seed``) gets one at welcome,
derived from the run's seed, the learner's session (random per learner process) and a
worker index the learner hands out, one per accepted hello and never reused in a
session. So two workers, a restarted worker, a compose replica or a second host never
replay each other's battles, and a restarted learner (a new session) never replays the
old session's. Indices are only handed out: a hello cannot name one. Two live workers
that chose the same seed get a warning, since their battles repeat each other's.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from coma_dist.learner.credit import CreditRule, batch_target, plan_grants, revoke_stalled, spend
from coma_dist.learner.roster import Roster, WorkerEntry
from coma_dist.learner.tasks import TaskBoard

from coma_dist.wire import messages as m
from coma_dist.wire.base import Message, WireError
from coma_dist.wire.episodes import spec_mismatch

MAX_WORKERS = 4096  # a flood of hellos from made-up identities cannot grow the roster past this
SEED_SPACE = 1 << 31  # derived seeds stay in int32 with room for seed + battle index
# what a worker's heartbeat reports, cumulative: CPU seconds (all, inside the env), env steps, seconds it did not
# step for want of credit / because its socket held a message back
WORKER_STATS = ("cpu_s", "env_cpu_s", "env_steps", "credit_wait_s", "send_wait_s")


def worker_seed(run_seed: int, session: str, index: int) -> int:
    """The seed of the ``index``-th worker of a learner session: a hash, so streams never overlap by design."""
    digest = hashlib.blake2b(f"{run_seed}:{session}:{index}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") % SEED_SPACE


@dataclass
class Snapshot:
    """What a welcome carries besides the session: the policy now and the run's description."""

    params: np.ndarray
    version: int
    epsilon: float
    config: dict
    spec: dict


class ControlPlane:
    def __init__(
        self,
        cfg,
        session: str,
        spec: dict,
        send: Callable[[bytes, Message], bool],
        metrics,
        snapshot: Callable[[], Snapshot],
        say: Callable[[str], None],
        log,
        on_job_done: Callable = lambda job: None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg, self.c, self.session, self.spec = cfg, cfg.cluster, session, spec
        self.send, self.metrics, self.snapshot, self.clock = send, metrics, snapshot, clock
        self.say, self.log = say, log
        self.roster = Roster(
            self.c.heartbeat_interval_s, self.c.liveness, clock=clock, task_timeout_s=self.c.eval_task_timeout_s
        )
        self.tasks = TaskBoard(self.c.eval_task_timeout_s, clock=clock)
        self.rule = CreditRule.from_config(cfg)
        self.next_index = 0
        self.eval_env_steps = 0  # env steps played in evaluation and fitness tasks (checkpointed by the owner)
        self.departed = dict.fromkeys(WORKER_STATS, 0.0)  # the last reported stats of workers that left
        self.on_job_done = on_job_done  # a finished evaluation or fitness job goes to its owner
        self._last_heartbeat = -math.inf

    # ------------------------------------------------------------ messages in
    def on_message(self, identity: bytes, msg: Message) -> None:
        entry = self.roster.seen(identity)
        if msg.type == m.HELLO:
            self.on_hello(identity, msg)
        elif entry is None:
            self.send(identity, m.make(m.BYE, sender="learner", reason="unknown worker: say hello"))
        elif msg.type == m.HEARTBEAT:
            self.on_heartbeat(entry, msg)
        elif msg.type == m.EVAL_RESULT:
            self.on_eval_result(identity, msg)
        elif msg.type == m.BYE:
            self.worker_gone(identity, timed_out=False)
        else:
            self.bad(WireError("type", f"{msg.type!r} is not sent to the learner"))

    def bad(self, err: WireError) -> None:
        self.metrics.bad_messages.labels(socket="control", reason=err.reason).inc()
        self.log(f"control:{err.reason}", f"dropped a bad control message ({err})")

    def refuse(self, identity: bytes, reason: str, text: str) -> None:
        self.metrics.refused_workers.labels(reason=reason).inc()
        self.log(f"refuse:{reason}", f"refused a worker: {text}")
        self.send(identity, m.make(m.REFUSE, sender="learner", reason=text))

    def on_hello(self, identity: bytes, msg: Message) -> None:
        """Refuse a hello the learner cannot serve, else (re)join the worker and welcome it."""
        refusal = self._refusal(identity, msg.body)
        if refusal is not None:
            self.refuse(identity, *refusal)
            return
        entry = self._join(identity, msg.body)
        self._welcome(entry)
        how = "its --seed" if entry.explicit_seed else "derived"
        self.say(
            f"worker {entry.name} joined (index {entry.index}, seed {entry.seed} {how}, "
            f"{entry.envs} battles; {len(self.roster)} connected)"
        )

    def _refusal(self, identity: bytes, body: m.HelloBody) -> tuple[str, str] | None:
        """(reason label, text) when the hello cannot be served: another env, a battle count out of range, a full
        roster."""
        diff = spec_mismatch(self.spec, body.spec) if body.spec is not None else []
        if diff:
            return "spec", f"worker {body.worker!r} env spec differs: " + "; ".join(diff)
        if not 0 <= body.envs <= 65536:  # 0: the learner's config decides
            return "envs", f"worker {body.worker!r} asks for {body.envs} battles"
        if identity not in self.roster.workers and len(self.roster) >= MAX_WORKERS:
            return "full", f"the learner already has {MAX_WORKERS} workers"
        return None

    def _join(self, identity: bytes, body: m.HelloBody) -> WorkerEntry:
        """A roster entry with a fresh index and its seed; older entries of the same connection or process go."""
        self.worker_gone(identity, timed_out=False, quiet=True)  # a hello again: start afresh
        for twin in self.roster.same_process(body.worker, body.host, body.pid):
            # the same worker process on a new connection (it lost the old one): the old entry's credit,
            # perhaps lost in flight with that connection, goes back to the budget now, not at its timeout
            self.worker_gone(twin.identity, timed_out=False, quiet=True)
        entry = self.roster.join(identity, body.worker, body.envs, body.host, body.pid)
        entry.index, self.next_index = self.next_index, self.next_index + 1
        entry.explicit_seed = body.seed is not None
        entry.seed = body.seed if entry.explicit_seed else worker_seed(self.cfg.seed, self.session, entry.index)
        self._warn_same_seed(entry)
        self.metrics.workers_connected.set(len(self.roster))
        self.metrics.worker_seed.labels(worker=entry.name[:64], index=str(entry.index)).set(entry.seed)
        return entry

    def _welcome(self, entry: WorkerEntry) -> None:
        """The session, the policy now (the snapshot), the run's config and spec, the worker's index and seed."""
        snap = self.snapshot()
        welcome = m.make(
            m.WELCOME,
            sender="learner",
            arrays={"params": snap.params},
            session=self.session,
            version=snap.version,
            epsilon=snap.epsilon,
            config=snap.config,
            spec=snap.spec,
            heartbeat_s=float(self.c.heartbeat_interval_s),
            liveness=self.c.liveness,
            worker_index=entry.index,
            seed=entry.seed,
        )
        self.send(entry.identity, welcome)

    def _warn_same_seed(self, entry: WorkerEntry) -> None:
        if not entry.explicit_seed:
            return
        twins = [
            w.name for w in self.roster.workers.values() if w is not entry and w.explicit_seed and w.seed == entry.seed
        ]
        if twins:
            self.metrics.seed_collisions.inc()
            self.say(
                f"warning: worker {entry.name} uses --seed {entry.seed} like {', '.join(twins[:3])}: "
                "their battles and sampling repeat each other's (leave --seed out to get distinct seeds)"
            )

    def on_heartbeat(self, entry: WorkerEntry, msg: Message) -> None:
        stats = msg.body.stats
        if not stats:  # an old-style or idle heartbeat: liveness only
            return
        if set(stats) - set(WORKER_STATS) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            for v in stats.values()
        ):
            self.bad(WireError("fields", f"heartbeat stats {sorted(stats)[:5]} not finite counters"))
            return
        entry.stats = {k: float(v) for k, v in stats.items()}

    def on_eval_result(self, identity: bytes, msg: Message) -> None:
        entry = self.roster.workers.get(identity)
        task_id = msg.body.task
        status, job = self.tasks.complete(task_id, identity, msg.arrays)
        if status != "ok":
            self.metrics.eval_tasks.labels(event="late").inc()
            if status != "late":
                self.bad(WireError(status, f"evaluation result {task_id[:40]!r}"))
            return
        if entry is not None and entry.task == task_id:
            entry.task, entry.tasks_done = None, entry.tasks_done + 1
        steps = int(np.asarray(msg.arrays["lengths"]).sum())
        self.metrics.eval_env_steps.inc(steps)
        self.metrics.eval_tasks.labels(event="completed").inc()
        self.eval_env_steps += steps
        if job is not None:
            self.on_job_done(job)

    def accept_episodes(self, sender: str, episodes: int) -> bool:
        """Charge an episodes message to its sender's credit; False: drop it (unknown sender, or beyond credit)."""
        entry = self.roster.by_sender(sender)
        if entry is not None:
            entry.settled = True  # it has built its battles (the join grace is over), though episodes are not liveness
        return spend(entry, episodes, self.clock())

    # ------------------------------------------------------------ workers leaving
    def worker_gone(self, identity: bytes, timed_out: bool, quiet: bool = False) -> None:
        entry = self.roster.leave(identity)
        if entry is not None:
            self._forget(entry, timed_out, quiet)

    def _forget(self, entry: WorkerEntry, timed_out: bool, quiet: bool = False) -> None:
        """A worker off the roster: its task goes back to the queue, its credit to the budget, the counts follow."""
        if entry.task is not None:
            self.tasks.requeue(entry.task)
            self.metrics.eval_tasks.labels(event="resent").inc()
        for k in WORKER_STATS:
            self.departed[k] += entry.stats.get(k, 0.0)
        if timed_out:
            self.metrics.heartbeat_timeouts.inc()
        self.metrics.workers_connected.set(len(self.roster))
        with contextlib.suppress(KeyError):
            self.metrics.worker_seed.remove(entry.name[:64], str(entry.index))
        if not quiet:
            self.say(f"worker {entry.name} {'timed out' if timed_out else 'left'} ({len(self.roster)} connected)")

    # ------------------------------------------------------------ every loop
    def housekeeping(self, queued: int, version: int) -> None:
        """Expire silent workers and late tasks, hand out tasks and credit, send heartbeats when due."""
        for entry in self.roster.expire():
            self._forget(entry, timed_out=True)
        for task in self.tasks.expired():
            for w in self.roster.workers.values():
                if w.task == task.id:
                    w.task = None
            self.metrics.eval_tasks.labels(event="resent").inc()
        self.assign_tasks(version)
        self.grant_credit(queued)
        now = self.clock()
        if now - self._last_heartbeat >= self.c.heartbeat_interval_s:
            self._last_heartbeat = now
            self.export_worker_totals()
            beat = m.make(m.HEARTBEAT, sender="learner", version=version, session=self.session, stats={})
            for identity in list(self.roster.workers):
                self.send(identity, beat)

    def battles(self) -> int:
        """Battles all live workers step (a worker that asked for 0 gets the config's count)."""
        default = self.c.worker_envs or self.cfg.env.n_envs
        return sum(w.envs or default for w in self.roster.workers.values())

    def batch_target(self) -> int:
        """Episodes the next update waits for (``learner/credit.py``: grows with the battles in flight)."""
        lr = self.cfg.learner
        return batch_target(lr.batch_episodes, lr.max_batch_episodes, self.cfg.env.n_envs, self.battles())

    def budget(self) -> int:
        """Queued + granted episodes allowed now (the intake's bound follows it)."""
        return self.rule.budget(len(self.roster), self.batch_target())

    def grant_credit(self, queued: int) -> None:
        """Revoke credit left idle too long, then grant free budget (``learner/credit.py`` has the rule)."""
        now = self.clock()
        workers = list(self.roster.workers.values())
        for entry in revoke_stalled(self.rule, workers, now):
            self.metrics.credit_revocations.inc()
            self.log(
                f"revoke:{entry.name}",
                f"revoked the credit of worker {entry.name} (nothing sent for {self.rule.timeout_s:.0f}s)",
            )
            self.send(entry.identity, m.make(m.CREDIT, sender="learner", episodes=0, session=self.session, revoke=True))
        for identity, n in plan_grants(self.rule, workers, queued, self.batch_target(), now).items():
            msg = m.make(m.CREDIT, sender="learner", episodes=n, session=self.session, revoke=False)
            if not self.send(identity, msg):
                self.roster.workers[identity].credit -= n

    def assign_tasks(self, version: int) -> None:
        for entry in self.roster.idle():
            task = self.tasks.next_pending()
            if task is None:
                return
            job = self.tasks.jobs[task.job]
            msg = m.make(
                m.EVAL_TASK,
                sender="learner",
                arrays={"params": job.params},
                task=task.id,
                session=self.session,
                version=job.version,
                episodes=task.episodes,
                seed=task.seed,
                greedy=task.mode == "greedy",
            )
            if self.send(entry.identity, msg):
                self.tasks.assigned(task, entry.identity)
                entry.task = task.id
                self.metrics.eval_tasks.labels(event="sent").inc()
            else:
                self.tasks.requeue(task.id)

    def say_goodbye(self, reason: str) -> None:
        bye = m.make(m.BYE, sender="learner", reason=reason)
        for identity in list(self.roster.workers):
            self.send(identity, bye)

    # ------------------------------------------------------------ figures
    def export_worker_totals(self) -> None:
        totals = self.worker_totals()
        for kind in ("cpu", "env_cpu", "credit_wait", "send_wait"):
            self.metrics.worker_seconds.labels(kind=kind).set(totals[f"{kind}_s"])
        self.metrics.worker_env_steps.set(totals["env_steps"])

    def worker_totals(self) -> dict[str, float]:
        """Cumulative worker stats: those still connected (last heartbeat) plus those that left."""
        totals = dict(self.departed)
        for w in self.roster.workers.values():
            for k in WORKER_STATS:
                totals[k] += w.stats.get(k, 0.0)
        return totals

    def worker_figures(self) -> dict:
        """The workers' own CPU figures (their heartbeats), for the summary: what one env step costs them."""
        t = self.worker_totals()
        steps = max(t["env_steps"], 1.0)
        return {
            "worker_cpu_s": t["cpu_s"],
            "worker_env_cpu_s": t["env_cpu_s"],
            "worker_env_steps": int(t["env_steps"]),
            "worker_cpu_us_per_step": 1e6 * t["cpu_s"] / steps,
            "worker_cpu_us_per_step_outside_env": 1e6 * (t["cpu_s"] - t["env_cpu_s"]) / steps,
            "worker_credit_wait_s": t["credit_wait_s"],
            "worker_send_wait_s": t["send_wait_s"],
        }
