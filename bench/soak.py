"""A chaos soak of the training service: the real daemons under a supervisor, faults injected at random.

    .venv/bin/python bench/soak.py [--minutes 20] [--faults 30] [--seed 0] [--workers 2] [--out runs/soak]
                                   [--config configs/3m.yaml] [--curve] [--min-win 0.9] [--force] [key=value ...]

Minutes long, not part of the suite (issue #31, item 3). One ``coma-learner`` (``--resume auto``, as every
deploy recipe runs it) and ``--workers`` ``coma-worker`` processes (one torch thread each, OMP_NUM_THREADS=1)
on 127.0.0.1, each worker behind its own TCP fault proxy (``tests/helpers/fault_proxy.py``, loopback only):
the learner binds the real ports, the workers dial their proxy's. This script is their supervisor, as systemd
or compose would be: a daemon that exits is started again a second later, and so is a learner that exits 0
without a finished run (a SIGTERM: it checkpointed; Kubernetes restarts it too). It stops once the learner
exits 0 with the run finished. Plaintext on loopback (the learner allows it); ``--curve`` runs CURVE keys
made by ``coma keys`` instead.

**Faults.** ``--faults`` of them from ``--seed``, one at a time, spread over the first 85% of ``--minutes``,
each once the cluster has settled after the previous one (learner training, every worker connected):
SIGKILL, SIGTERM and SIGSTOP of a worker (SIGCONT after 1 s to 3 liveness windows), SIGKILL and SIGTERM of
the learner (at least two kills, and one learner fault in the last quarter of the window), and link faults
on one worker's link or all: a blackhole (bytes held, or dropped, longer than the liveness window, healed with
or without a reset), a one-way delay of 0.1-1.5 s for 5-20 s, a cut (every connection reset).

**t_max.** A ``t_max=`` override fixes it. Otherwise it follows the budget: the first learner gets
``ASSUMED_STEPS_PER_S`` x the time to 93% of ``--minutes``, and each restart of the learner (the config
allows another t_max on resume) gets the env steps the run has made per wall second so far, faults included,
times the time left; never below ``MIN_T_MAX`` (where 3m reliably trains to a greedy win rate of 0.9 on this
cluster) nor below the run's t_env. So a 20-minute soak lasts about 20 minutes whatever the machine's speed.
Checkpoints every ``CHECKPOINT_INTERVAL`` env steps, so learner kills often land near a checkpoint write.

**Accounting.** Every daemon's /metrics is read each second and just before each fault. Episodes sent (the
workers' ``coma_worker_episodes_total``, per process) minus the episodes the run kept (the summary's trained
and stale-dropped episodes and the final checkpoint's intake) are the episodes lost; what each fault had in
flight bounds them: for every fault, the learner's credit budget then (queued plus granted episodes never
exceed it, so no more can be on the wire); for a learner kill also the episodes it accepted since its last
checkpoint (from the checkpoints' counters and its ``episodes_received``), which a resume rolls back; at the
end, the credit budget then.

**Checks**, each PASS or FAIL (exit 1 on any FAIL): the run finished; metrics.jsonl parses, has no
duplicated row, train rows strictly increasing in t_env with consecutive versions, one evaluation row per
``eval.interval`` crossing up to t_max, evaluation rows strictly increasing in t_env, one final evaluation;
every checkpoint loads with ``weights_only=True`` (each one as it appears, before pruning takes it, and all
those left at the end); the final greedy win rate >= ``--min-win``; episodes lost within the in-flight bound;
no daemon hung, stalled or exited unasked; the workers exited 0 after the finish; ``--faults`` faults injected.

``--out`` (default runs/soak) gets ``run/`` (the run directory), ``logs/`` (each process's stdout and
stderr), ``soak.json`` (every figure) and ``soak.md`` (a short table). Progress goes to stderr every 15 s.
Everything started here is stopped on exit, Ctrl-C included.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from itertools import pairwise
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # this process only loads checkpoints; the daemons get thread_env(1)

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # coma_dist and tests.helpers from the checkout
    sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from prometheus_client.parser import text_string_to_metric_families  # noqa: E402

from coma_dist.config import Config, de_active, split_overrides  # noqa: E402
from coma_dist.loader import load_config  # noqa: E402
from coma_dist.service.process import thread_env  # noqa: E402
from coma_dist.train.run_dir import CHECKPOINT_PREFIX, load_checkpoint  # noqa: E402
from tests.helpers.fault_proxy import FaultProxy  # noqa: E402

HOST = "127.0.0.1"  # every socket of the soak: daemons, proxies, metrics
TICK_S = 0.2
SCRAPE_S = 1.0
PROGRESS_S = 15.0
RESTART_DELAY_S = 1.0
START_TIMEOUT_S = 120.0
LEARNER_STOP_S = 90.0  # a SIGTERM'd learner checkpoints and leaves; still running after this is a hang
WORKER_STOP_S = 20.0
KILL_WAIT_S = 10.0
FINISH_WAIT_S = 30.0  # the workers exit 0 within this of the learner's finished run (its goodbye says so)
SETTLE_MAX_S = 60.0  # a fault waits this long past its time for the cluster to settle, then goes in anyway
STALL_S = 180.0  # a live learner whose t_env has not moved for this long (no fault pending) has stalled
CRASH_LOOP = 5  # unasked exits of one daemon in a row before the soak gives up
WARMUP_S = 20.0  # no fault before this (the first batches, the first checkpoint)
FAULT_END = 0.85  # faults are planned in the first 85% of the budget ...
FAULT_LAST = 0.92  # ... and one that could not go in before 92% is skipped
TRAIN_END = 0.93  # the adaptive t_max aims to end training here (then the final evaluation)
ASSUMED_STEPS_PER_S = 4000  # the first learner's t_max: env steps per wall second, faults included (measured 5,200)
MIN_T_MAX = 600_000  # 3m on this cluster: greedy 0.9 from about 450k on (2 workers, 2 cores)
MIN_MORE_STEPS = 20_000  # a restarted learner always trains at least this much more
CHECKPOINT_INTERVAL = 20_000
T_MAX_ROUND = 10_000

LEARNER_KINDS = ("learner_sigkill", "learner_sigterm")
WORKER_KINDS = ("worker_sigkill", "worker_sigterm", "worker_sigstop")
LINK_KINDS = ("link_blackhole", "link_delay", "link_cut")
KINDS = (*LEARNER_KINDS, *WORKER_KINDS, *LINK_KINDS)
FILL_POOL = (*WORKER_KINDS, *WORKER_KINDS, *LINK_KINDS, *LINK_KINDS, *LEARNER_KINDS)  # the random rest
EXPECTED_STATUS = {"worker_sigkill": 137, "worker_sigterm": 143, "learner_sigkill": 137, "learner_sigterm": 0}

LEARNER_SERIES = {
    "coma_learner_episodes_received_total": "received",
    "coma_learner_episodes_trained_total": "trained",
    "coma_learner_intake_episodes": "intake",
    "coma_learner_credit_budget_episodes": "budget",
    "coma_learner_workers_connected": "workers",
    "coma_learner_worker_heartbeat_timeouts_total": "heartbeat_timeouts",
    "coma_learner_credit_revocations_total": "revocations",
    "coma_learner_bad_messages_total": "bad_messages",
    "coma_learner_episodes_dropped_total": "dropped",  # by reason: dropped_stale, dropped_session, ...
}
WORKER_SERIES = {
    "coma_worker_episodes_total": "sent",
    "coma_worker_reconnects_total": "reconnects",
    "coma_worker_learner_connected": "connected",
}


def say(text: str) -> None:
    print(f"soak: {text}", file=sys.stderr, flush=True)


def status(rc: int | None) -> int | None:
    """A Popen return code as a shell shows it: 128 + N for death by signal N."""
    return 128 - rc if rc is not None and rc < 0 else rc


def free_ports(n: int) -> list[int]:
    """``n`` distinct loopback ports that were free a moment ago (held together, so never the same one twice)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind((HOST, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def scrape(port: int, series: dict[str, str], timeout_s: float = 1.0) -> dict[str, float] | None:
    """The wanted series of a daemon's /metrics, summed over labels (``dropped`` also per reason); None if down."""
    try:
        with urllib.request.urlopen(f"http://{HOST}:{port}/metrics", timeout=timeout_s) as reply:
            text = reply.read().decode()
    except (OSError, ValueError):
        return None
    out: dict[str, float] = {}
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            key = series.get(sample.name)
            if key is None:
                continue
            out[key] = out.get(key, 0.0) + float(sample.value)
            if "reason" in sample.labels and key == "dropped":
                out[f"dropped_{sample.labels['reason']}"] = float(sample.value)
    return out


def last_train_t_env(path: Path) -> int:
    """The t_env of metrics.jsonl's last train row, from its tail (the file grows to megabytes)."""
    try:
        with path.open("rb") as handle:
            handle.seek(max(0, handle.seek(0, os.SEEK_END) - 65536))
            lines = handle.read().decode(errors="replace").splitlines()
    except OSError:
        return 0
    for line in reversed(lines):
        with contextlib.suppress(ValueError):
            row = json.loads(line)
            if isinstance(row, dict) and row.get("kind") == "train":
                return int(row["t_env"])
    return 0


def read_rows(path: Path) -> tuple[list[dict], list[str]]:
    """metrics.jsonl's rows and its raw lines; a line that is not a JSON object raises ValueError."""
    lines = [line for line in path.read_text().splitlines() if line.strip()] if path.exists() else []
    rows = [json.loads(line) for line in lines]
    if any(not isinstance(r, dict) for r in rows):
        raise ValueError("a row is not a JSON object")
    return rows, lines


# ---------------------------------------------------------------- the fault plan


@dataclass
class Fault:
    """One planned fault; what it found and did is filled in when it goes in."""

    at_s: float
    kind: str
    target: str  # a worker's name, "learner", or "all" (every link)
    duration_s: float = 0.0
    drop: bool = False  # link_blackhole: throw the bytes away (else hold them)
    reset: bool = False  # link_blackhole: RST the connections on healing
    latency_ms: float = 0.0
    injected_s: float | None = None
    settled: bool = True
    in_flight: dict = field(default_factory=dict)
    note: str = ""


def fault_kinds(n: int, rng: random.Random) -> list[str]:
    """``n`` kinds: two or more learner kills, a learner SIGTERM, each other kind once, then random ones; a
    learner fault among the last quarter, so the last restart sets t_max from a late rate."""
    kills = min(n, max(2, round(0.15 * n)))
    terms = min(n - kills, max(1, round(0.07 * n))) if n >= 4 else 0
    others = [*WORKER_KINDS, *LINK_KINDS]
    rng.shuffle(others)
    kinds = ["learner_sigkill"] * kills + ["learner_sigterm"] * terms + others[: max(0, n - kills - terms)]
    kinds += [rng.choice(FILL_POOL) for _ in range(n - len(kinds))]
    rng.shuffle(kinds)
    tail = range(n - max(1, n // 4), n)
    if n and not any(kinds[i] in LEARNER_KINDS for i in tail):
        first = next(i for i, k in enumerate(kinds) if k in LEARNER_KINDS)
        last = rng.choice(list(tail))
        kinds[first], kinds[last] = kinds[last], kinds[first]
    return kinds


def plan_faults(n: int, seed: int, workers: int, start_s: float, end_s: float, liveness_s: float) -> list[Fault]:
    """The soak's faults, all drawn from ``seed``: one per equal slot of [start_s, end_s], at a random point."""
    rng = random.Random(seed)
    slot = (end_s - start_s) / max(n, 1)
    plan = []
    for i, kind in enumerate(fault_kinds(n, rng)):
        at = start_s + (i + rng.uniform(0.15, 0.85)) * slot
        worker = f"w{rng.randrange(workers)}"
        link = "all" if rng.random() < 0.25 else worker
        fault = Fault(at, kind, "learner" if kind in LEARNER_KINDS else link if kind in LINK_KINDS else worker)
        if kind == "worker_sigstop":
            fault.duration_s = rng.uniform(1.0, 3 * liveness_s)
        elif kind == "link_blackhole":
            fault.duration_s = rng.uniform(liveness_s + 1, 3 * liveness_s)
            fault.drop = rng.random() < 0.3
            fault.reset = not fault.drop and rng.random() < 0.3
        elif kind == "link_delay":
            fault.duration_s, fault.latency_ms = rng.uniform(5.0, 20.0), rng.uniform(100.0, 1500.0)
        plan.append(fault)
    return plan


# ---------------------------------------------------------------- supervised daemons


@dataclass
class Life:
    """One process of a daemon: when it ran, what its /metrics said last, how it ended."""

    pid: int
    started_s: float
    started_wall: float
    t_max: int = 0  # learner: the t_max it was started with
    start_ledger: int = 0  # learner: episodes in the checkpoint it resumed (trained + queued + dropped stale)
    last: dict[str, float] = field(default_factory=dict)
    scraped_s: float | None = None
    ended_s: float | None = None
    rc: int | None = None
    fault: int | None = None  # the fault that ended it (an index into the plan)
    received: int = 0  # learner: episodes it accepted, the best figure at its end
    rolled_back: int = 0  # learner: episodes accepted since the checkpoint a resume goes back to


class Daemon:
    """A supervised daemon: its current process, every life it had, and a restart when one is due."""

    def __init__(self, name: str, argv: Callable[[], list[str]], logs: Path, metrics_port: int) -> None:
        self.name, self.argv, self.logs, self.metrics_port = name, argv, logs, metrics_port
        self.role = "learner" if name == "learner" else "worker"
        self.series = LEARNER_SERIES if self.role == "learner" else WORKER_SERIES
        self.proc: subprocess.Popen | None = None
        self.lives: list[Life] = []
        self.restart_at: float | None = None
        self.exit0_pending = False  # a worker's exit 0 waiting for the learner's finish to explain it
        self.stopped = False  # SIGSTOPped now
        self.stop_deadline: float | None = None  # a stop signal must have ended it by then, else it hangs
        self.signalled_s = 0.0
        self.unasked = 0  # exits in a row that no fault caused
        self.done = False

    def start(self, now: float, **life) -> None:
        """A new process, in its own session (a Ctrl-C reaches this script, which stops the daemons in order)."""
        k = len(self.lives)
        with (
            open(self.logs / f"{self.name}.{k}.out", "wb") as out,
            open(self.logs / f"{self.name}.{k}.err", "wb") as err,
        ):
            self.proc = subprocess.Popen(
                self.argv(),
                cwd=ROOT,
                env=dict(os.environ, **thread_env(1)),
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                start_new_session=True,
            )
        self.lives.append(Life(self.proc.pid, now, time.time(), **life))
        self.restart_at, self.exit0_pending, self.stopped, self.stop_deadline = None, False, False, None

    @property
    def life(self) -> Life:
        return self.lives[-1]

    @property
    def restarts(self) -> int:
        return max(0, len(self.lives) - 1)

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def exited(self, now: float) -> int | None:
        """The exit status, once, right after the process ended (else None)."""
        if self.proc is None or self.life.rc is not None:
            return None
        rc = self.proc.poll()
        if rc is None:
            return None
        self.life.rc, self.life.ended_s = rc, now
        self.stopped, self.stop_deadline = False, None
        return rc

    def send(self, sig: int) -> None:
        if self.running():
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)

    def scrape(self, now: float) -> dict[str, float] | None:
        """Its /metrics now (not while SIGSTOPped: the server would not answer), kept as this life's last word."""
        if not self.running() or self.stopped:
            return None
        values = scrape(self.metrics_port, self.series)
        if values is not None:
            self.life.last, self.life.scraped_s = values, now
        return values

    def stderr_tail(self, chars: int = 600) -> str:
        path = self.logs / f"{self.name}.{len(self.lives) - 1}.err"
        return path.read_text(errors="replace")[-chars:] if path.exists() else ""


# ---------------------------------------------------------------- checkpoints


class CheckpointWatch:
    """Loads every checkpoint as it appears (``weights_only``; before pruning can take it) and keeps its ledger."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.loaded: dict[str, dict] = {}  # name -> {"mtime_ns", "t_env", "ledger", "intake", ...}
        self.corrupt: dict[str, str] = {}
        self.rewrites = 0  # a name written again (a stop at the step of the last periodic checkpoint)
        self.vanished = 0  # pruned before it could be loaded

    def poll(self) -> None:
        for path in sorted(self.folder.glob(f"{CHECKPOINT_PREFIX}*.pt")):
            try:
                mtime = path.stat().st_mtime_ns
            except FileNotFoundError:
                continue
            seen = self.loaded.get(path.name)
            if seen is not None and seen["mtime_ns"] == mtime:
                continue
            self._load(path, mtime, seen is not None)

    def _load(self, path: Path, mtime: int, again: bool) -> None:
        try:
            ckpt = load_checkpoint(path)
        except FileNotFoundError:
            self.vanished += 1
            return
        except Exception as exc:  # noqa: BLE001 - any failure to load is the finding
            self.corrupt[path.name] = f"{type(exc).__name__}: {exc}"
            return
        self.rewrites += again
        self.loaded[path.name] = {"mtime_ns": mtime, **checkpoint_ledger(ckpt, path.name)}
        if not self.loaded[path.name]["name_matches"]:
            self.corrupt[path.name] = f"holds t_env {self.loaded[path.name]['t_env']}, not the one in its name"

    def latest(self) -> dict | None:
        """The newest checkpoint on disk now (what ``--resume auto`` continues), loaded."""
        self.poll()
        names = sorted(p.name for p in self.folder.glob(f"{CHECKPOINT_PREFIX}*.pt"))
        return self.loaded.get(names[-1]) if names else None

    def latest_ledger(self) -> int:
        latest = self.latest()
        return latest["ledger"] if latest else 0


def checkpoint_ledger(ckpt: dict, name: str) -> dict:
    """What a checkpoint holds of the run's episodes: trained, queued in the intake, dropped as stale."""
    counters, intake = ckpt["counters"], ckpt.get("intake", {})
    queued, stale = len(intake.get("queue", [])), int(intake.get("dropped_stale", 0))
    t_env = int(counters["t_env"])
    return {
        "t_env": t_env,
        "episodes": int(counters["episodes"]),
        "intake": queued,
        "stale": stale,
        "ledger": int(counters["episodes"]) + queued + stale,
        "name_matches": name == f"{CHECKPOINT_PREFIX}{t_env:012d}.pt",
    }


# ---------------------------------------------------------------- the soak


@dataclass
class Check:
    name: str
    ok: bool
    detail: str


class Soak:
    def __init__(self, args: argparse.Namespace, overrides: list[str]) -> None:
        self.args, self.user_overrides = args, overrides
        self.out = Path(args.out)
        self.run_dir, self.logs = self.out / "run", self.out / "logs"
        self.defaults = [f"logging.checkpoint_interval={CHECKPOINT_INTERVAL}"]
        self.fixed_t_max = next((int(o.split("=", 1)[1]) for o in overrides if o.startswith("t_max=")), None)
        self.cfg: Config = load_config(args.config, [*self.defaults, *overrides])
        c = self.cfg.cluster
        self.liveness_s = c.heartbeat_interval_s * c.liveness
        self.budget_s = args.minutes * 60.0
        self.worker_envs = c.worker_envs or max(1, -(-self.cfg.env.n_envs // args.workers))
        ports = free_ports(4 + args.workers)
        self.learner_ports, self.learner_metrics, self.worker_metrics = ports[:3], ports[3], ports[4:]
        self.plan = plan_faults(
            args.faults,
            args.seed,
            args.workers,
            min(WARMUP_S, 0.1 * self.budget_s),
            FAULT_END * self.budget_s,
            self.liveness_s,
        )
        self.proxies: list[FaultProxy] = []
        self.learner: Daemon | None = None
        self.workers: list[Daemon] = []
        self.ckpts = CheckpointWatch(self.run_dir / "checkpoints")
        self.next_fault = 0
        self.healing: tuple[float, Callable[[], None], Fault] | None = None
        self.events: list[dict] = []
        self.t0 = time.monotonic()
        self.t_env = 0
        self.t_env_moved_s = 0.0
        self.first_train_s: float | None = None
        self.finished_s: float | None = None
        self.interrupted = False
        self.aborted = ""
        self.end_budget = 0
        self.stalled: set[int] = set()  # learner pids said to have stalled
        self.lingering: list[str] = []  # workers still up when the soak stopped waiting after the finish

    # ------------------------------------------------------------ set-up
    def now(self) -> float:
        return time.monotonic() - self.t0

    def event(self, what: str, **extra) -> None:
        self.events.append({"at_s": round(self.now(), 1), "what": what, **extra})
        say(what)

    def prepare(self) -> None:
        """A fresh output folder (``--force`` clears this script's own files in it), keys when ``--curve``."""
        owned = [self.run_dir, self.logs, self.out / "keys", self.out / "soak.json", self.out / "soak.md"]
        if any(p.exists() for p in owned):
            if not self.args.force:
                raise SystemExit(f"soak: {self.out} holds an earlier soak; pass --force to replace it, or --out")
            for p in owned:
                shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
        self.logs.mkdir(parents=True)
        if self.args.curve:
            names = [f"w{i}" for i in range(self.args.workers)]
            keys = [sys.executable, "-m", "coma_dist.cli", "keys", str(self.out / "keys"), "--clients", *names]
            subprocess.run(keys, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)

    def command(self, script: str, module: str) -> list[str]:
        """The installed console script (what a deploy runs), else the same entry point as a module."""
        exe = Path(sys.executable).parent / script
        return [str(exe)] if exe.is_file() else [sys.executable, "-m", module]

    def learner_argv(self) -> list[str]:
        e, p, c = self.learner_ports
        argv = [
            *self.command("coma-learner", "coma_dist.learner.cli"),
            self.args.config,
            *self.defaults,
            *self.user_overrides,
            *([] if self.fixed_t_max else [f"t_max={self.t_max}"]),
            *["--bind", HOST, "--episode-port", str(e), "--param-port", str(p), "--control-port", str(c)],
            *["--metrics-port", str(self.learner_metrics), "--threads", "1", "--device", "cpu"],
            *["--run-dir", str(self.run_dir), "--resume", "auto", "--endpoints-file", str(self.endpoints_file)],
        ]
        return argv + (["--keys-dir", str(self.out / "keys")] if self.args.curve else [])

    def worker_argv(self, i: int) -> list[str]:
        e, p, c = self.proxies[i].ports
        argv = [
            *self.command("coma-worker", "coma_dist.workers.cli"),
            *["--learner", HOST, "--episode-port", str(e), "--param-port", str(p), "--control-port", str(c)],
            *["--id", f"w{i}", "--threads", "1", "--device", "cpu", "--envs", str(self.worker_envs)],
            *["--metrics-port", str(self.worker_metrics[i])],
        ]
        return argv + (["--keys-dir", str(self.out / "keys"), "--client-name", f"w{i}"] if self.args.curve else [])

    @property
    def endpoints_file(self) -> Path:
        return self.out / "learner.endpoints.json"

    def start(self) -> None:
        """Learner first (workers would only back off against a learner not yet listening), then the workers."""
        self.t_max = self.fixed_t_max or self.adaptive_t_max()
        self.proxies = [FaultProxy(self.learner_ports) for _ in range(self.args.workers)]
        self.learner = Daemon("learner", self.learner_argv, self.logs, self.learner_metrics)
        self.start_learner()
        self.wait_listening()
        for i in range(self.args.workers):
            worker = Daemon(f"w{i}", lambda i=i: self.worker_argv(i), self.logs, self.worker_metrics[i])
            worker.start(self.now())
            self.workers.append(worker)
        say(
            f"learner on {HOST}:{self.learner_ports[0]}-{self.learner_ports[2]}, {self.args.workers} worker(s) "
            f"through proxies {[p.ports[0] for p in self.proxies]}, {self.worker_envs} battles each; t_max "
            f"{self.t_max:,}{'' if self.fixed_t_max else ' (follows the budget)'}; {len(self.plan)} faults "
            f"planned up to {self.plan[-1].at_s if self.plan else 0:.0f}s of {self.budget_s:.0f}s; run {self.run_dir}"
        )

    def start_learner(self) -> None:
        if not self.fixed_t_max and self.learner.lives:
            self.t_max = self.adaptive_t_max()
        self.learner.start(self.now(), t_max=self.t_max, start_ledger=self.ckpts.latest_ledger())

    def wait_listening(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError, ValueError):
                if json.loads(self.endpoints_file.read_text()).get("pid") == self.learner.proc.pid:
                    return
            if not self.learner.running():
                raise SystemExit(
                    f"soak: the learner exited {status(self.learner.proc.poll())} at start:\n"
                    f"{self.learner.stderr_tail()}"
                )
            time.sleep(0.1)
        raise SystemExit(f"soak: the learner did not listen within {START_TIMEOUT_S:.0f}s")

    def adaptive_t_max(self) -> int:
        """Env steps the run makes per wall second so far (faults included) times the training time left."""
        now = self.now()
        if self.first_train_s is not None and self.t_env > 0 and now - self.first_train_s > 30:
            rate = self.t_env / (now - self.first_train_s)
        else:
            rate = ASSUMED_STEPS_PER_S
        left = max(0.0, TRAIN_END * self.budget_s - now - 10.0)  # 10 s: the restart and the workers' rejoining
        want = max(self.t_env + rate * left, MIN_T_MAX, self.t_env + MIN_MORE_STEPS)
        return int(math.ceil(want / T_MAX_ROUND) * T_MAX_ROUND)

    # ------------------------------------------------------------ the loop
    def loop(self) -> None:
        last_scrape = last_progress = -1e9
        deadline = self.budget_s * 1.5 + 300.0
        while not self.interrupted and not self.aborted:
            now = self.now()
            self.supervise(now)
            if self.finished_s is not None and (
                all(not w.running() for w in self.workers) or now - self.finished_s > FINISH_WAIT_S
            ):
                self.lingering = [w.name for w in self.workers if w.running()]
                return
            if self.healing is not None and now >= self.healing[0]:
                self.healing[1]()
                self.healing = None
            if now - last_scrape >= SCRAPE_S:
                self.observe(now)
                last_scrape = now
            if self.finished_s is None:
                self.maybe_inject(now)
            if now - last_progress >= PROGRESS_S:
                self.progress(now)
                last_progress = now
            if now > deadline:
                self.aborted = f"the run did not finish within {deadline:.0f}s"
                self.event(self.aborted)
            time.sleep(TICK_S)

    def daemons(self) -> list[Daemon]:
        return [d for d in (self.learner, *self.workers) if d is not None]

    def supervise(self, now: float) -> None:
        """Exits, hangs and restarts, as a restart policy would."""
        for d in self.daemons():
            rc = d.exited(now)
            if rc is not None:
                self.on_exit(d, rc, now)
            elif d.stop_deadline is not None and now > d.stop_deadline and d.running():
                waited = now - d.signalled_s
                self.event(
                    f"{d.name} (pid {d.proc.pid}) still up {waited:.0f}s after its signal: hung; SIGKILL", hang=1
                )
                d.send(signal.SIGCONT)
                d.send(signal.SIGKILL)
                d.stop_deadline = None
            if d.restart_at is not None and now >= d.restart_at and self.finished_s is None:
                if d.exit0_pending:
                    self.event(f"{d.name} exited 0 but the run has not finished: restarting", unasked=d.name)
                self.start_learner() if d is self.learner else d.start(now)

    def on_exit(self, d: Daemon, rc: int, now: float) -> None:
        life = d.life
        fault = self.plan[life.fault] if life.fault is not None else None
        if d is self.learner:
            self.learner_ended(life, rc, fault)
            if rc == 0 and self.run_finished(life):
                self.finished_s, d.done = now, True
                say(f"the learner finished the run (t_env {self.t_env:,}); waiting for the workers")
                return
        if self.finished_s is not None:
            d.done = True
            if rc != 0:
                self.event(f"{d.name} exited {status(rc)} after the run finished", after_finish=d.name)
            return
        if d is not self.learner and rc == 0 and fault is None:  # the learner's finish may not be seen yet
            d.exit0_pending, d.restart_at = True, now + FINISH_WAIT_S
            return
        if fault is None:
            d.unasked += 1
            self.event(f"{d.name} exited {status(rc)} unasked: {d.stderr_tail(300)!r}", unasked=d.name)
            if d.unasked >= CRASH_LOOP:
                self.aborted = f"{d.name} exited {CRASH_LOOP} times in a row unasked"
        else:
            d.unasked = 0
            want = EXPECTED_STATUS.get(fault.kind)
            if want is not None and status(rc) != want:
                fault.note += f"exit {status(rc)}, not {want}; "
        d.restart_at = now + RESTART_DELAY_S

    def learner_ended(self, life: Life, rc: int, fault: Fault | None) -> None:
        """What the learner's life took with it: the episodes it accepted since the checkpoint a resume returns to."""
        latest = self.ckpts.latest_ledger()
        received = int(life.last.get("received", 0))
        if rc == 0 or (fault is not None and fault.kind == "learner_sigterm"):  # it checkpointed on the way out
            received = max(received, latest - life.start_ledger)
        life.received = received
        life.rolled_back = max(0, life.start_ledger + received - latest)
        if rc == 0:
            self.end_budget = int(life.last.get("budget", 0))
        if fault is not None:
            fault.in_flight["since_checkpoint"] = life.rolled_back

    def run_finished(self, life: Life) -> bool:
        path = self.run_dir / "summary.json"
        try:
            if path.stat().st_mtime < life.started_wall:
                return False
            summary = json.loads(path.read_text())
        except (OSError, ValueError):
            return False
        return not summary.get("interrupted") and bool(summary.get("final_evaluation"))

    def observe(self, now: float) -> None:
        """Every daemon's /metrics, new checkpoints, the run's t_env; a stall is said once."""
        for d in self.daemons():
            d.scrape(now)
        self.ckpts.poll()
        t_env = last_train_t_env(self.run_dir / "metrics.jsonl")
        if t_env != self.t_env:
            self.t_env, self.t_env_moved_s = t_env, now
            if self.first_train_s is None:
                self.first_train_s = now
        pid = self.learner.life.pid
        quiet = now - max(self.t_env_moved_s, self.learner.life.started_s) > STALL_S
        up = self.healing is None and self.learner.running() and self.finished_s is None
        if quiet and up and pid not in self.stalled:
            self.stalled.add(pid)
            self.event(f"t_env has not moved from {self.t_env:,} for {STALL_S:.0f}s, learner up", stall=1)

    def progress(self, now: float) -> None:
        faults = sum(f.injected_s is not None for f in self.plan)
        last = next((f.kind for f in reversed(self.plan) if f.injected_s is not None), "none")
        connected = int(self.learner.life.last.get("workers", 0)) if self.learner.running() else 0
        say(
            f"{now:.0f}/{self.budget_s:.0f}s | t_env {self.t_env:,} of {self.t_max:,} | faults {faults}/"
            f"{len(self.plan)} (last {last}) | restarts learner {self.learner.restarts}, workers "
            f"{sum(w.restarts for w in self.workers)} | workers connected {connected}/{len(self.workers)} | "
            f"checkpoints {len(self.ckpts.loaded)}"
        )

    # ------------------------------------------------------------ faults
    def settled(self) -> bool:
        """Learner up and trained since its start, every worker up and connected, nothing healing."""
        learner = self.learner
        if self.healing is not None or not learner.running() or not all(w.running() for w in self.workers):
            return False
        recent = learner.life.scraped_s is not None and self.now() - learner.life.scraped_s < 3 * SCRAPE_S
        last = learner.life.last
        return recent and last.get("trained", 0) > 0 and last.get("workers", 0) >= len(self.workers)

    def maybe_inject(self, now: float) -> None:
        if self.next_fault >= len(self.plan) or now < self.plan[self.next_fault].at_s:
            return
        fault = self.plan[self.next_fault]
        if now > FAULT_LAST * self.budget_s:
            self.event(f"fault {self.next_fault + 1} ({fault.kind}) skipped: too late in the budget", skipped=1)
            self.next_fault += 1
            return
        settled = self.settled()
        if not settled and (now - fault.at_s < SETTLE_MAX_S or self.healing is not None):
            return
        fault.settled = settled
        self.inject(self.next_fault, now)
        self.next_fault += 1

    def inject(self, index: int, now: float) -> None:
        """What is in flight (a fresh scrape), then the fault; a lasting one heals later (``self.healing``)."""
        fault = self.plan[index]
        before = self.learner.scrape(now) or {}
        budget, intake = int(before.get("budget", 0)), int(before.get("intake", 0))
        fault.in_flight = {"credit_budget": budget, "intake": intake, "transit_bound": budget}
        fault.injected_s = now
        kind = fault.kind
        if kind in LEARNER_KINDS or kind in WORKER_KINDS:
            target = self.learner if kind in LEARNER_KINDS else self.workers[int(fault.target[1:])]
            target.scrape(now)  # its last word before the signal
            self.signal_daemon(index, target, fault, now)
        else:
            self.break_link(fault, now)
        say(f"fault {index + 1}/{len(self.plan)}: {describe(fault)}{'' if fault.settled else ' (unsettled)'}")

    def signal_daemon(self, index: int, d: Daemon, fault: Fault, now: float) -> None:
        if fault.kind == "worker_sigstop":
            d.send(signal.SIGSTOP)
            d.stopped = True

            def resume() -> None:
                d.send(signal.SIGCONT)
                d.stopped = False

            self.healing = (now + fault.duration_s, resume, fault)
            return
        d.life.fault = index
        sig = signal.SIGKILL if fault.kind.endswith("sigkill") else signal.SIGTERM
        grace = KILL_WAIT_S if sig == signal.SIGKILL else LEARNER_STOP_S if d is self.learner else WORKER_STOP_S
        d.stop_deadline, d.signalled_s = now + grace, now
        d.send(sig)

    def links(self, fault: Fault) -> list[FaultProxy]:
        return self.proxies if fault.target == "all" else [self.proxies[int(fault.target[1:])]]

    def break_link(self, fault: Fault, now: float) -> None:
        links = self.links(fault)
        if fault.kind == "link_cut":
            fault.note += f"{sum(p.reset() for p in links)} connections reset; "
        elif fault.kind == "link_delay":
            for p in links:
                p.set_latency(fault.latency_ms)
            self.healing = (now + fault.duration_s, lambda: [p.set_latency(0.0) for p in links], fault)
        else:
            for p in links:
                p.blackhole(True, drop=fault.drop)
            self.healing = (
                now + fault.duration_s,
                lambda: [p.blackhole(False, reset=fault.reset) for p in links],
                fault,
            )

    # ------------------------------------------------------------ stopping
    def stop_all(self) -> None:
        """Nothing left running: SIGCONT the stopped, SIGTERM the learner (it checkpoints) then the workers,
        SIGKILL whatever is still up after its grace, then the proxies."""
        for d in self.daemons():
            d.send(signal.SIGCONT)
        for group, grace in (([self.learner], LEARNER_STOP_S), (self.workers, WORKER_STOP_S)):
            live = [d for d in group if d is not None and d.running()]
            for d in live:
                d.send(signal.SIGTERM)
            deadline = time.monotonic() + grace
            for d in live:
                try:
                    d.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    d.proc.kill()
                    d.proc.wait()
                d.exited(self.now())
        for p in self.proxies:
            p.close()

    # ------------------------------------------------------------ the report
    def accounting(self, summary: dict) -> dict:
        """Episodes sent, kept and lost, and the bound on the loss from what was in flight at each fault."""
        sent = sum(int(life.last.get("sent", 0)) for w in self.workers for life in w.lives)
        lives = self.learner.lives
        final = self.ckpts.latest() or {}
        trained, stale = int(summary.get("episodes", 0)), int(summary.get("episodes_dropped_stale", 0))
        queued = int(final.get("intake", 0))
        lost = sent - trained - stale - queued
        rolled = sum(life.rolled_back for life in lives)
        injected = [f for f in self.plan if f.injected_s is not None]
        bound = sum(f.in_flight.get("transit_bound", 0) + f.in_flight.get("since_checkpoint", 0) for f in injected)
        kills = sum(f.kind == "worker_sigkill" for f in injected)
        return {
            "sent": sent,
            "received": sum(life.received for life in lives),
            "trained": trained,
            "dropped_stale": stale,
            "intake_at_end": queued,
            "lost": lost,
            "lost_in_learner": rolled,
            "lost_on_wire": lost - rolled,
            "dropped_session": int(sum(life.last.get("dropped_session", 0) for life in lives)),
            "dropped_no_credit": int(sum(life.last.get("dropped_no_credit", 0) for life in lives)),
            "in_flight_bound": bound + self.end_budget,
            "end_credit_budget": self.end_budget,
            "scrape_slack": kills * self.cfg.cluster.episodes_per_message,
        }

    def metrics_checks(self) -> list[Check]:
        """metrics.jsonl: parses; no duplicate; train rows in order, versions consecutive; every evaluation."""
        try:
            rows, lines = read_rows(self.run_dir / "metrics.jsonl")
        except (OSError, ValueError) as exc:
            return [Check("metrics.jsonl parses", False, str(exc))]
        train = [r for r in rows if r.get("kind") == "train"]
        evals = [r for r in rows if r.get("kind") == "eval" and not r.get("final")]
        finals = [r for r in rows if r.get("kind") == "eval" and r.get("final")]
        dup_lines = len(lines) - len(set(lines))
        t = [int(r["t_env"]) for r in train]
        disorder = sum(b <= a for a, b in pairwise(t))
        versions = [r.get("version") for r in train]
        consecutive = None not in versions and not de_active(self.cfg)  # a DE adoption is a version of its own
        gaps = sum(b != a + 1 for a, b in pairwise(versions)) if consecutive else 0
        e = [int(r["t_env"]) for r in evals]
        missing, extra = expected_evals(t, self.final_t_max(), self.cfg.eval.interval, e)
        late = [(a, b) for a, b in pairwise(e) if b <= a]  # (t_env logged, then a t_env not after it)
        final_ok = len(finals) == 1 and bool(t) and finals[0]["t_env"] == t[-1]
        return [
            Check(
                "metrics.jsonl: no duplicated row",
                dup_lines == 0 and len(set(t)) == len(t) and len(set(e)) == len(e),
                f"{len(rows)} rows; {dup_lines} duplicated lines",
            ),
            Check(
                "metrics.jsonl: train rows strictly increasing",
                disorder == 0 and gaps == 0,
                f"{len(train)} train rows; {disorder} out of order, {gaps} version gaps",
            ),
            Check(
                "metrics.jsonl: an evaluation row at every interval",
                not missing and not extra,
                f"{len(e)} rows (eval.interval {self.cfg.eval.interval:,}); missing at t_env {missing[:10]}"
                f"{'...' if len(missing) > 10 else ''}, unexpected {extra[:10]}",
            ),
            Check(
                "metrics.jsonl: evaluation rows strictly increasing",
                not late,
                f"{len(late)} logged after a later one: {late[:5]}",
            ),
            Check("metrics.jsonl: one final evaluation", final_ok, f"{len(finals)} final rows"),
        ]

    def final_t_max(self) -> int:
        return self.learner.life.t_max or self.fixed_t_max or self.t_max

    def checks(self, summary: dict, acct: dict) -> list[Check]:
        finished = self.finished_s is not None and not summary.get("interrupted", True)
        self.ckpts.poll()
        left = sorted(self.ckpts.folder.glob(f"{CHECKPOINT_PREFIX}*.pt"))
        bad_now = [p.name for p in left if not loads(p)]
        strays = sorted(p.name for p in self.ckpts.folder.glob("*.tmp"))
        win = summary.get("final_greedy_win_rate")
        injected = sum(f.injected_s is not None for f in self.plan)
        hangs = [e for e in self.events if "hang" in e or "stall" in e]
        unasked = [e for e in self.events if "unasked" in e or "after_finish" in e]
        not_zero = [f"{w.name} {status(w.life.rc)}" for w in self.workers if w.life.rc != 0 or w.name in self.lingering]
        return [
            Check(
                "the run finished",
                finished,
                f"learner exit {status(self.learner.life.rc)}, t_env "
                f"{summary.get('env_steps', 0):,} of t_max {self.final_t_max():,}",
            ),
            *self.metrics_checks(),
            Check(
                "every checkpoint loads",
                not self.ckpts.corrupt and not bad_now and bool(self.ckpts.loaded),
                f"{len(self.ckpts.loaded)} written and loaded, {len(left)} left, corrupt "
                f"{sorted(self.ckpts.corrupt) + bad_now}; stray temporary files {strays}",
            ),
            Check(
                f"final greedy win rate >= {self.args.min_win}", win is not None and win >= self.args.min_win, f"{win}"
            ),
            Check(
                "episodes lost within what was in flight",
                -acct["scrape_slack"] <= acct["lost"] <= acct["in_flight_bound"],
                f"lost {acct['lost']:,} <= bound {acct['in_flight_bound']:,}",
            ),
            Check("no daemon hung or stalled", not hangs, "; ".join(e["what"] for e in hangs)[:300]),
            Check("no daemon exited unasked", not unasked, "; ".join(e["what"] for e in unasked)[:300]),
            Check("the workers exited 0 after the finish", finished and not not_zero, f"not: {not_zero}"),
            Check(f"{len(self.plan)} faults injected", injected >= len(self.plan), f"{injected}"),
        ]

    def report(self) -> int:
        try:
            summary = json.loads((self.run_dir / "summary.json").read_text())
        except (OSError, ValueError):
            summary = {}
        acct = self.accounting(summary)
        checks = self.checks(summary, acct)
        if self.aborted or self.interrupted:
            checks.append(Check("the soak ran to its end", False, self.aborted or "interrupted"))
        data = self.figures(summary, acct, checks)
        (self.out / "soak.json").write_text(json.dumps(data, indent=2) + "\n")
        (self.out / "soak.md").write_text(markdown(data))
        for c in checks:
            print(f"{'PASS' if c.ok else 'FAIL'}  {c.name}: {c.detail}", flush=True)
        print(f"soak: figures in {self.out / 'soak.json'}, table in {self.out / 'soak.md'}", flush=True)
        return 0 if all(c.ok for c in checks) else 1

    def service_figures(self) -> dict:
        """The daemons' own counts of what the faults did to them, summed over every process."""

        def total(daemons: list[Daemon], key: str) -> int:
            return int(sum(life.last.get(key, 0) for d in daemons for life in d.lives))

        return {
            "worker_reconnects": total(self.workers, "reconnects"),
            "heartbeat_timeouts": total([self.learner], "heartbeat_timeouts"),
            "credit_revocations": total([self.learner], "revocations"),
            "bad_messages": total([self.learner], "bad_messages"),
        }

    def figures(self, summary: dict, acct: dict, checks: list[Check]) -> dict:
        injected = [f for f in self.plan if f.injected_s is not None]
        by_kind = {k: sum(f.kind == k for f in injected) for k in KINDS}
        learner_lives = [
            {
                "pid": life.pid,
                "t_max": life.t_max,
                "exit": status(life.rc),
                "received": life.received,
                "rolled_back": life.rolled_back,
            }
            for life in self.learner.lives
        ]
        return {
            "args": {**vars(self.args), "overrides": self.user_overrides},
            "duration_s": round(self.now(), 1),
            "t_env": summary.get("env_steps", self.t_env),
            "t_max": self.final_t_max(),
            "steps_per_s": round(self.t_env / max(1.0, self.now() - (self.first_train_s or 0.0)), 1),
            "final_greedy_win_rate": summary.get("final_greedy_win_rate"),
            "faults_injected": len(injected),
            "faults_by_kind": by_kind,
            "restarts": {
                "learner": self.learner.restarts,
                "workers": sum(w.restarts for w in self.workers),
                **{w.name: w.restarts for w in self.workers},
            },
            "checkpoints": {
                "written": len(self.ckpts.loaded),
                "rewritten": self.ckpts.rewrites,
                "pruned_before_loading": self.ckpts.vanished,
                "corrupt": self.ckpts.corrupt,
            },
            "episodes": acct,
            "service": self.service_figures(),
            "soak_cpu_s": round(time.process_time(), 1),  # this script: the proxies' forwarding, scrapes, loads
            "learner_lives": learner_lives,
            "faults": [asdict(f) for f in self.plan],
            "events": self.events,
            "checks": [asdict(c) for c in checks],
            "summary": summary,
        }


def expected_evals(train_t: list[int], t_max: int, interval: int, seen: list[int]) -> tuple[list[int], list[int]]:
    """(missing, unexpected) evaluation t_envs. The driver submits one at the top of its loop once t_env reaches
    the next multiple of ``interval``, at that t_env (0 or a train row's), while t_env < t_max."""
    if not interval:
        return [], sorted(set(seen))
    tops = sorted({0, *(t for t in train_t if t < t_max)})
    want, k, i = [], 0, 0
    while i < len(tops):
        while i < len(tops) and tops[i] < k * interval:
            i += 1
        if i < len(tops):
            want.append(tops[i])
            k = tops[i] // interval + 1
    return sorted(set(want) - set(seen)), sorted(set(seen) - set(want))


def loads(path: Path) -> bool:
    try:
        load_checkpoint(path)
    except FileNotFoundError:
        return True  # pruned meanwhile
    except Exception:  # noqa: BLE001
        return False
    return True


def describe(f: Fault) -> str:
    if f.kind == "worker_sigstop":
        return f"SIGSTOP {f.target} for {f.duration_s:.1f}s"
    if f.kind == "link_blackhole":
        return (
            f"blackhole link {f.target} for {f.duration_s:.1f}s ({'dropping' if f.drop else 'holding'} bytes"
            f"{', reset on healing' if f.reset else ''})"
        )
    if f.kind == "link_delay":
        return f"delay link {f.target} by {f.latency_ms:.0f} ms for {f.duration_s:.1f}s"
    if f.kind == "link_cut":
        return f"cut link {f.target}"
    return f"{f.kind.split('_')[1].upper()} {f.target}"


def markdown(data: dict) -> str:
    e = data["episodes"]
    rows = [
        ("duration", f"{data['duration_s']:.0f} s"),
        ("t_env / t_max", f"{data['t_env']:,} / {data['t_max']:,} ({data['steps_per_s']:,.0f} env steps/s)"),
        (
            "faults injected",
            f"{data['faults_injected']}: " + ", ".join(f"{k} {v}" for k, v in data["faults_by_kind"].items() if v),
        ),
        ("restarts", ", ".join(f"{k} {v}" for k, v in data["restarts"].items())),
        ("checkpoints written", f"{data['checkpoints']['written']} (corrupt {len(data['checkpoints']['corrupt'])})"),
        ("episodes sent / kept", f"{e['sent']:,} / {e['trained'] + e['dropped_stale'] + e['intake_at_end']:,}"),
        (
            "episodes lost (learner / wire)",
            f"{e['lost']:,} ({e['lost_in_learner']:,} / {e['lost_on_wire']:,}); "
            f"in-flight bound {e['in_flight_bound']:,}",
        ),
        ("final greedy win rate", f"{data['final_greedy_win_rate']}"),
        ("the daemons saw", ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in data["service"].items())),
    ]
    out = ["# Chaos soak", "", "| figure | value |", "| --- | --- |", *(f"| {a} | {b} |" for a, b in rows), ""]
    out += ["| # | at (s) | fault | in flight (transit / since checkpoint) | note |", "| --- | --- | --- | --- | --- |"]
    for i, f in enumerate(data["faults"], 1):
        if f["injected_s"] is None:
            continue
        fl = f["in_flight"]
        out.append(
            f"| {i} | {f['injected_s']:.0f} | {describe(Fault(**f))} | {fl.get('transit_bound', 0)} / "
            f"{fl.get('since_checkpoint', '-')} | {f['note'].rstrip('; ')} |"
        )
    out += ["", "| check | result | detail |", "| --- | --- | --- |"]
    out += [f"| {c['name']} | {'PASS' if c['ok'] else 'FAIL'} | {c['detail']} |" for c in data["checks"]]
    return "\n".join(out) + "\n"


def parse_args() -> tuple[argparse.Namespace, list[str]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=20.0, help="the soak's length (default 20)")
    ap.add_argument("--faults", type=int, default=30, help="faults to inject over it (default 30)")
    ap.add_argument("--seed", type=int, default=0, help="draws the faults (the run's own seed is seed=...)")
    ap.add_argument("--workers", type=int, default=2, help="coma-worker processes, 1 thread each (default 2)")
    ap.add_argument("--config", default="configs/3m.yaml")
    ap.add_argument("--out", default="runs/soak")
    ap.add_argument("--curve", action="store_true", help="CURVE keys from `coma keys` (default: loopback plaintext)")
    ap.add_argument("--min-win", type=float, default=0.9, help="the final greedy win rate to reach (default 0.9)")
    ap.add_argument("--force", action="store_true", help="replace an earlier soak in --out")
    args, extra = ap.parse_known_args()
    overrides, unknown = split_overrides(extra)
    if unknown:
        ap.error(f"unrecognized arguments: {' '.join(unknown)}")
    if args.minutes <= 0 or args.faults < 0 or args.workers < 1:
        ap.error("--minutes must be > 0, --faults >= 0 and --workers >= 1")
    return args, overrides


def main() -> int:
    args, overrides = parse_args()
    torch.set_num_threads(1)
    soak = Soak(args, overrides)
    soak.prepare()

    def interrupt(signum, _frame) -> None:
        soak.interrupted = True

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        soak.start()
        soak.loop()
    finally:
        soak.stop_all()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    code = soak.report()
    return 130 if soak.interrupted else code


if __name__ == "__main__":
    sys.exit(main())
