"""``coma train CONFIG`` without ``--inline``: a learner and N workers as processes on this machine.

A subprocess launcher: it starts the daemons as ``python -m coma_dist.learner.cli`` /
``python -m coma_dist.workers.cli`` and imports none of their code.

The supervisor writes the resolved config once, starts ``coma-learner`` on free ports
(it reports them in ``<run_dir>/endpoints.json``), then N ``coma-worker`` processes with
thread counts that add up to the cores (the learner gets what the workers leave) and
``env.n_envs`` battles split between them. Every process gets its pools set on purpose
(``coma_dist/service/process.py``: torch intra-op ``--threads`` and one inter-op thread,
``OMP``/``MKL``/``OPENBLAS``/``NUMBA``/... variables), and a plan that asks for more busy
threads than there are cores (``workers=2`` on 2 cores: learner + 2 workers) is said in one
line at start: the processes then time-share the cores and such a cluster is slower than
the default one (``docs/training.md``, "Local cluster on few cores"). The
learner's progress line is the cluster's. A worker that dies is restarted with back-off
(``cluster.restart_workers`` times; the learner carries on with the others meanwhile).
Ctrl-C or SIGTERM stops the learner first (it checkpoints), then the workers. The exit
status is non-zero when any part failed: the learner's own status, or 1 when a worker
exhausted its restarts; 130 after an interrupt.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from coma_dist.config import Config, save_config
from coma_dist.service.process import cores, thread_env
from coma_dist.train.run_dir import claim_run_dir, default_run_dir

START_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class ClusterPlan:
    """How a local cluster uses the cores: processes, their threads, each worker's battles."""

    workers: int
    worker_threads: int
    learner_threads: int
    worker_envs: int
    cores: int

    @property
    def busy_threads(self) -> int:
        """Threads that compute: the learner's and every worker's torch threads (one process each at 1)."""
        return self.learner_threads + self.workers * self.worker_threads

    @property
    def oversubscribed(self) -> bool:
        return self.busy_threads > self.cores

    def warning(self, n_envs: int) -> str | None:
        """One line when the plan asks for more busy threads than cores, else None."""
        if not self.oversubscribed:
            return None
        fits = max(1, (self.cores - 1) // max(1, self.worker_threads))
        split = (
            f"; each worker steps {self.worker_envs} of the {n_envs} battles, which costs more CPU per env "
            f"step than {n_envs} in one (cluster.worker_envs={n_envs} keeps {n_envs} each, with larger batches)"
            if self.workers > 1 and self.worker_envs < n_envs
            else ""
        )
        advice = (
            f"expect fewer env steps/s than workers={fits}, the default here (bench/cluster_speed.py "
            f"--workers {fits},{self.workers} measures both)"
            if self.workers > fits
            else "lower cluster.learner_threads or cluster.worker_threads to fit them"
        )
        return (
            f"coma: note: workers={self.workers} asks for {self.busy_threads} busy threads (the learner's "
            f"{self.learner_threads} + {self.workers} x {self.worker_threads}) on {_count(self.cores, 'core')}: "
            f"the processes time-share the cores{split}; {advice}"
        )


def plan_cluster(cfg: Config, n_cores: int) -> ClusterPlan:
    """Workers (``cluster.workers``, default one per core but one), threads that add up to the cores where they
    can (the learner gets what the workers leave, at least one), and the battles each worker steps."""
    c = cfg.cluster
    workers = c.workers or max(1, n_cores - 1)
    learner = c.learner_threads or max(1, n_cores - workers * c.worker_threads)
    # the battles of env.n_envs are split over the workers, so the cluster has as many in flight as inline
    # (and the same policy-lag structure); cluster.worker_envs sets a per-worker count instead
    envs = c.worker_envs or max(1, -(-cfg.env.n_envs // workers))
    return ClusterPlan(workers, c.worker_threads, learner, envs, n_cores)


@dataclass
class Child:
    name: str
    argv: list[str]
    env: dict[str, str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    restart_at: float = 0.0
    failed: bool = False

    def start(self) -> None:
        self.proc = subprocess.Popen(self.argv, env=self.env)

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()


class LocalCluster:
    def __init__(self, cfg: Config, resume: bool = False, quiet: bool = False) -> None:
        self.cfg, self.resume, self.quiet = cfg, resume, quiet
        self.run_dir = Path(default_run_dir(cfg))
        self.plan = plan_cluster(cfg, cores())
        self.n_workers, self.worker_threads = self.plan.workers, self.plan.worker_threads
        self.learner_threads, self.worker_envs = self.plan.learner_threads, self.plan.worker_envs
        self.interrupted = False
        self.learner: Child | None = None
        self.workers: list[Child] = []

    # ------------------------------------------------------------ starting
    def _env(self, threads: int) -> dict[str, str]:
        """The daemons run from the installed package (editable or not): no PYTHONPATH needed. Their lines are
        the cluster's progress, printed plain (no timestamps) unless ``COMA_LOG_FORMAT`` says otherwise."""
        return dict(os.environ, **thread_env(threads), COMA_LOG_FORMAT=os.environ.get("COMA_LOG_FORMAT", "plain"))

    def _start_learner(self) -> dict:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        resolved = self.run_dir / "cluster_config.yaml"
        save_config(self.cfg, resolved)
        ends_file = self.run_dir / "endpoints.json"
        ends_file.unlink(missing_ok=True)
        argv = [
            sys.executable,
            "-m",
            "coma_dist.learner.cli",
            str(resolved),
            "--episode-port",
            "0",
            "--param-port",
            "0",
            "--control-port",
            "0",
            "--threads",
            str(self.learner_threads),
            "--endpoints-file",
            str(ends_file),
        ]
        argv += ["--resume"] if self.resume else []
        argv += ["--quiet"] if self.quiet else []
        self.learner = Child("learner", argv, self._env(self.learner_threads))
        self.learner.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if ends_file.exists():
                try:
                    return json.loads(ends_file.read_text())
                except json.JSONDecodeError:  # being written
                    pass
            if self.learner.poll() is not None:
                raise ClusterError(f"the learner exited with status {self.learner.poll()} before listening")
            time.sleep(0.05)
        raise ClusterError(f"the learner did not start listening within {START_TIMEOUT_S:.0f}s")

    def _worker_argv(self, i: int, ends: dict) -> list[str]:
        """No --seed: the learner hands every worker (and every restart of one) a distinct seed at welcome."""
        c = self.cfg.cluster
        argv = [
            sys.executable,
            "-m",
            "coma_dist.workers.cli",
            "--learner",
            "127.0.0.1",
            "--episode-port",
            str(ends["episode_port"]),
            "--param-port",
            str(ends["param_port"]),
            "--control-port",
            str(ends["control_port"]),
            "--id",
            f"w{i}",
            "--threads",
            str(self.worker_threads),
            "--device",
            "cpu",
        ]
        if c.worker_metrics_port:
            argv += ["--metrics-port", str(c.worker_metrics_port + i)]
        argv += ["--envs", str(self.worker_envs)]
        if c.curve:
            argv += ["--keys-dir", c.keys_dir]
        return argv + (["--quiet"] if self.quiet else [])

    # ------------------------------------------------------------ running
    def run(self) -> int:
        previous = {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            if note := self.plan.warning(self.cfg.env.n_envs):  # said even with --quiet: it explains the speed
                print(note, file=sys.stderr, flush=True)
            ends = self._start_learner()
            if not self.quiet:
                print(
                    f"coma: local cluster: learner ({_count(self.learner_threads, 'thread')}) + "
                    f"{_count(self.n_workers, 'worker')} ({_count(self.worker_threads, 'thread')} each) on "
                    f"{_count(cores(), 'core')}; run dir {self.run_dir}",
                    flush=True,
                )
            self.ends = ends
            for i in range(self.n_workers):
                child = Child(f"w{i}", self._worker_argv(i, ends), self._env(self.worker_threads))
                child.start()
                self.workers.append(child)
            return self._supervise()
        except ClusterError as exc:
            print(f"coma: error: {exc}", file=sys.stderr)
            return 1
        finally:
            self._stop_all()
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _on_signal(self, signum, _frame) -> None:
        self.interrupted = True
        if self.learner is not None and self.learner.poll() is None:
            self.learner.proc.send_signal(signal.SIGTERM)

    def _supervise(self) -> int:
        restart_cap = self.cfg.cluster.restart_workers
        while True:
            rc = self.learner.poll()
            if rc is not None:
                break
            now = time.monotonic()
            for w in self.workers:
                code = w.poll()
                if code is None or code == 0 or w.failed or self.interrupted:
                    continue
                if w.restart_at == 0.0:
                    if w.restarts >= restart_cap or code == 2:  # 2: refused or misconfigured, a retry won't help
                        w.failed = True
                        print(f"coma: worker {w.name} exited with status {code}; no restarts left", file=sys.stderr)
                        continue
                    w.restart_at = now + min(2.0**w.restarts, 30.0)
                    print(f"coma: worker {w.name} exited with status {code}; restarting", file=sys.stderr)
                elif now >= w.restart_at:
                    w.restarts += 1
                    w.restart_at = 0.0
                    w.start()
            if self.workers and all(w.failed for w in self.workers) and not self.interrupted:  # (0: run done)
                return self._all_workers_gone()
            time.sleep(0.1)
        if self.interrupted:  # the workers wait for a resumed learner; this cluster is done with them
            return 130
        self._wait_workers()
        if rc != 0:
            return rc
        return 1 if any(w.failed for w in self.workers) else 0

    def _all_workers_gone(self) -> int:
        """No worker left to feed the learner: stop it (it checkpoints) rather than sit idle until killed."""
        print(
            "coma: error: every worker is gone for good (see their errors above); stopping the learner "
            "(it saves a checkpoint): fix the cause, then run again with --resume",
            file=sys.stderr,
        )
        self.learner.proc.send_signal(signal.SIGTERM)
        try:
            self.learner.proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.learner.proc.kill()
        return 1

    def _wait_workers(self) -> None:
        """After the learner's goodbye the workers stop by themselves; stragglers get SIGTERM."""
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and any(w.poll() is None for w in self.workers):
            time.sleep(0.05)

    def _stop_all(self) -> None:
        children = [c for c in [self.learner, *self.workers] if c is not None and c.poll() is None]
        for child in children:
            child.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for child in children:
            try:
                child.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()


class ClusterError(RuntimeError):
    """A part of the local cluster could not start."""


def train_cluster(
    cfg: Config, resume: str | bool | None = False, quiet: bool = False, force: bool = False
) -> tuple[int, dict | None]:
    """Run the local cluster to the end; (exit status, the learner's summary if it wrote one).

    A fresh run refuses a run directory that already holds one unless ``force`` archives it;
    ``resume`` as for ``train_inline`` (``"auto"``: continue when there is a checkpoint).
    """
    resume = claim_run_dir(default_run_dir(cfg), resume, force, say=None if quiet else print)
    cluster = LocalCluster(cfg, resume=resume, quiet=quiet)
    summary_path = cluster.run_dir / "summary.json"
    before = summary_path.stat().st_mtime if summary_path.exists() else None
    rc = cluster.run()
    if summary_path.exists() and summary_path.stat().st_mtime != before:
        return rc, json.loads(summary_path.read_text())
    return rc, None


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")
