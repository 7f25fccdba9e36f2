"""Inline trainer vs the local cluster with 1, 2 and 4 workers: same map, same budget, one run after another.

    .venv/bin/python bench/cluster_speed.py 3m [--steps 100000] [--workers 1,2,4] [--repeat 1] [--no-inline]
                                             [--seed 0] [--json] [key=value ...]
    .venv/bin/python bench/cluster_speed.py 3m --threads-check [--steps 20000]

Never two trainings at once: each run gets the whole machine. Every run has its own
run directory under ``--run-root`` (kept for inspection), periodic evaluation off
(``eval.interval=0``) and the final greedy evaluation on, so the summary has a final
win rate. Figures per run:

* env steps/s: summary ``env_steps / wall_s`` (start-up before the learner listens and the
  final evaluation are outside ``wall_s``; ``total_s`` is the run's whole wall time), and its
  ratio to the inline trainer measured in the same invocation;
* learner busy: the share of ``wall_s`` spent in updates. Cluster: the sum of ``update_s``
  over the train lines of metrics.jsonl. Inline: the time inside ``learner.train`` (timed
  here by wrapping it), in a process that also simulates;
* policy lag (rows, in versions): p50 / p95 / max from the run's summary (both trainers tally
  row lags the same way). Should an inline summary lack them, they are counted here from the
  trained episodes' ``version`` row tags against the update count they are trained at;
* stale: episodes the learner dropped for exceeding ``cluster.max_policy_lag``, and their
  share of all episodes it accepted (inline: none);
* bytes per env step on the episode socket: the learner's own wire counters
  (``coma_learner_wire_received_bytes_total{socket="episodes"}`` over
  ``coma_learner_env_steps_received_total``), scraped from its /metrics endpoint while it
  runs. Also printed once: the same figure estimated from a real ``episodes`` message
  (``encode(pack_episodes(...))`` of collector episodes, ``cluster.episodes_per_message`` per message);
* final greedy win rate;
* CPU, the figures the neighbours of a shared machine disturb least: worker CPU per env step
  (``worker_cpu_us_per_step`` of the summary: the workers' own process CPU over the env steps
  they made, from their heartbeats) and learner CPU per update (``learner_cpu_s / updates``
  of the summary), each with its ratio to the workers=1 run of the same repetition;
* ``x w=1``: env steps/s over that of the workers=1 run of the same repetition (when
  ``--workers`` holds 1); with ``--repeat N`` the sizes run interleaved (1,2,4,1,2,4,...) and a
  last table gives the median of each paired ratio;
* from ``/proc`` while a run trains (its processes are this one's children): threads per
  process, threads that used over 5% of a core, and involuntary context switches per second
  (the learner preempted: processes outnumbering the cores show here first).

``--threads-check`` reproduces the oversubscription pitfall (``coma_dist/service/process.py``):
the inline trainer alone and beside a second CPU-heavy torch process (an MLP training loop),
first with default (unpinned) thread counts, then with pinned counts that add up to the
cores (``torch.set_num_threads`` and ``OMP_NUM_THREADS`` = 1 each on 2 cores), reporting env
steps/s for each and the ratio "beside / alone".
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

if "--inline-child" not in sys.argv:  # a --threads-check child keeps the thread settings it was started with
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # the runs set their own counts; this pins only the rest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # the learner/ and workers/ packages, when not installed
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from coma_dist.config import Config, split_overrides  # noqa: E402
from coma_dist.loader import load_config  # noqa: E402
from coma_dist.service.process import THREAD_VARS, cores, thread_env  # noqa: E402
from coma_dist.train.lag import lag_quantile  # noqa: E402

SCRAPE_INTERVAL_S = 1.0
LAG_BINS = 65  # as the learner's tally: the last bin holds every lag >= 64
HOG_CODE = """
import signal, sys, time, torch
if len(sys.argv) > 1:
    torch.set_num_threads(int(sys.argv[1]))
net = torch.nn.Sequential(torch.nn.Linear(160, 128), torch.nn.ReLU(), torch.nn.Linear(128, 128), torch.nn.ReLU(),
                          torch.nn.Linear(128, 9))
opt = torch.optim.RMSprop(net.parameters(), lr=1e-4)
x, y = torch.randn(2880, 160), torch.randn(2880, 9)
n, t0 = 0, time.perf_counter()
def done(*_):
    print(f"{n / (time.perf_counter() - t0):.3f} {torch.get_num_threads()}", flush=True)
    sys.exit(0)
signal.signal(signal.SIGTERM, done)
while True:
    loss = ((net(x) - y) ** 2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    n += 1
"""


# ---------------------------------------------------------------- helpers
def say(text: str) -> None:
    print(f"cluster_speed: {text}", file=sys.stderr, flush=True)


class Ticker:
    """A progress line on stderr every ``interval_s``: which run, elapsed, env steps so far."""

    def __init__(self, label: str, budget: int, steps_fn, interval_s: float) -> None:
        self.label, self.budget, self.steps_fn, self.interval_s = label, budget, steps_fn, interval_s
        self.started = time.monotonic()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> Ticker:
        say(f"{self.label}: started")
        self.thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self.stop.set()
        self.thread.join()
        say(f"{self.label}: done in {time.monotonic() - self.started:.0f}s")

    def _loop(self) -> None:
        while not self.stop.wait(self.interval_s):
            steps = self.steps_fn() if self.steps_fn is not None else None
            done = f", t_env {steps:,}/{self.budget:,}" if steps is not None else ""
            say(f"{self.label}: {time.monotonic() - self.started:.0f}s elapsed{done}")


class Scraper:
    """Reads the learner's /metrics (its port is in ``endpoints.json``) every second while it runs."""

    WANTED = {
        ("coma_learner_wire_received_bytes_total", "episodes"): "episode_bytes",
        ("coma_learner_env_steps_received_total", None): "env_steps_received",
        ("coma_learner_env_steps_trained_total", None): "env_steps_trained",
        ("coma_learner_episodes_dropped_total", "stale"): "dropped_stale",
        ("process_cpu_seconds_total", None): "learner_cpu_s",
    }

    def __init__(self, run_dir: Path) -> None:
        self.ends_file = run_dir / "endpoints.json"
        self.last: dict[str, float] = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> Scraper:
        self.thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self.stop.set()
        self.thread.join()

    def _loop(self) -> None:
        from prometheus_client.parser import text_string_to_metric_families

        url = None
        while not self.stop.wait(SCRAPE_INTERVAL_S):
            if url is None:
                try:
                    port = json.loads(self.ends_file.read_text())["metrics_port"]
                except (OSError, ValueError, KeyError):
                    continue
                url = f"http://127.0.0.1:{port}/metrics"
            try:
                with urllib.request.urlopen(url, timeout=2) as resp:
                    text = resp.read().decode()
            except OSError:  # not up yet, or gone (the learner has finished)
                continue
            values = {}
            for family in text_string_to_metric_families(text):
                for sample in family.samples:
                    key = (sample.name, sample.labels.get("socket", sample.labels.get("reason")))
                    if key in self.WANTED:
                        values[self.WANTED[key]] = sample.value
            self.last = values


class ProcSampler:
    """Reads ``/proc`` of this process's daemon children (learner, workers) every second while a run trains.

    Per process: threads, CPU per thread and context switches, from the first sample that sees
    every process (+1 s) to the last; summarised per role in ``figures()``.
    """

    ROLES = (("coma_dist.learner.cli", "learner"), ("coma_dist.workers.cli", "worker"))

    def __init__(self, expected: int) -> None:
        self.expected = expected
        self.first: dict[int, tuple[float, dict]] = {}
        self.last: dict[int, tuple[float, dict]] = {}
        self.roles: dict[int, str] = {}
        self.most: dict[int, int] = {}  # most threads seen (a daemon stopping ends some before the last sample)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> ProcSampler:
        if Path("/proc/self/task").is_dir():
            self.thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join()

    def _loop(self) -> None:
        ready_at = None
        while not self.stop.wait(SCRAPE_INTERVAL_S):
            now = time.monotonic()
            for pid, role in self._children():
                snap = _proc_snapshot(pid)
                if snap is None:
                    continue
                self.roles[pid] = role
                if ready_at is not None and now >= ready_at:
                    self.first.setdefault(pid, (now, snap))
                    self.last[pid] = (now, snap)
                    self.most[pid] = max(self.most.get(pid, 0), len(snap["threads"]))
            if ready_at is None and len(self.roles) >= self.expected:
                ready_at = now + 1.0

    def _children(self) -> list[tuple[int, str]]:
        me, out = os.getpid(), []
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
                if int(stat.rsplit(")", 1)[1].split()[1]) != me:
                    continue
                argv = Path(f"/proc/{entry}/cmdline").read_text()
            except (OSError, ValueError, IndexError):
                continue
            role = next((r for key, r in self.ROLES if key in argv), None)
            if role is not None:
                out.append((int(entry), role))
        return out

    def figures(self) -> dict:
        out: dict[str, float | int | None] = {}
        for role in ("learner", "worker"):
            per = []
            for pid, r in self.roles.items():
                if r != role or pid not in self.first or self.last[pid][0] <= self.first[pid][0]:
                    continue
                (t0, a), (t1, b) = self.first[pid], self.last[pid]
                dt = t1 - t0
                busy = [tid for tid, cpu in b["threads"].items() if (cpu - a["threads"].get(tid, 0.0)) / dt > 0.05]
                per.append(
                    {
                        "threads_n": self.most[pid],
                        "busy_threads": len(busy),
                        "cpu": (b["cpu"] - a["cpu"]) / dt,
                        "nvcsw_s": (b["nvcsw"] - a["nvcsw"]) / dt,
                        "vcsw_s": (b["vcsw"] - a["vcsw"]) / dt,
                    }
                )
            for key in ("threads_n", "busy_threads", "cpu", "nvcsw_s", "vcsw_s"):
                out[f"{role}_{key}"] = float(np.mean([p[key] for p in per])) if per else None
        return out


def _proc_snapshot(pid: int) -> dict | None:
    """CPU seconds per thread and the context-switch counters of one process, or None when it is gone."""
    tick = os.sysconf("SC_CLK_TCK")
    threads = {}
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError):
                fields = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
                threads[tid] = (int(fields[11]) + int(fields[12])) / tick
        status = dict(
            line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line
        )
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return {
        "threads": threads,
        "cpu": (int(fields[11]) + int(fields[12])) / tick,
        "nvcsw": int(status.get("nonvoluntary_ctxt_switches", 0)),
        "vcsw": int(status.get("voluntary_ctxt_switches", 0)),
    }


def encoded_bytes_per_step(cfg: Config, episodes_per_message: int, seed: int) -> dict:
    """Bytes on the wire per env step of a real ``episodes`` message (collector episodes, untrained actor)."""
    import torch

    from coma_dist.envs.factory import make_env
    from coma_dist.nn.inputs import make_actor
    from coma_dist.train.streaming import StreamingCollector
    from coma_dist.wire.codec import encode
    from coma_dist.wire.episodes import pack_episodes

    env = make_env(cfg.env, seed=seed, n_envs=min(cfg.env.n_envs, 16))
    info = env.get_env_info()
    actor = make_actor(info, cfg.actor)
    collector = StreamingCollector(
        env, actor, cfg.actor, info, torch.device("cpu"), torch.Generator().manual_seed(seed), batch_episodes=1
    )
    want = 8 * episodes_per_message
    while len(collector.finished) < want:
        collector.step(0.5)
    episodes = collector.pop_finished(want)
    nbytes = steps = 0
    for i in range(0, want, episodes_per_message):
        chunk = episodes[i : i + episodes_per_message]
        nbytes += sum(len(f) for f in encode(pack_episodes(chunk, session="0" * 16, sender="w0", seq=i)))
        steps += sum(e["length"] for e in chunk)
    return {
        "bytes_per_step": nbytes / steps,
        "bytes_per_message": nbytes / (want // episodes_per_message),
        "mean_episode_length": steps / want,
        "episodes_per_message": episodes_per_message,
    }


# ---------------------------------------------------------------- the runs
def base_overrides(args, run_dir: Path) -> list[str]:
    return [
        f"map={args.map}",
        f"t_max={args.steps}",
        f"seed={args.seed}",
        "eval.interval=0",
        "eval.greedy=true",
        "eval.sampled=false",
        "logging.checkpoint_interval=0",
        f"run_dir={run_dir}",
        *args.overrides,
    ]


def run_inline(cfg: Config, label: str, progress_s: float) -> dict:
    from coma_dist.train.inline import InlineTrainer

    started = time.monotonic()
    trainer = InlineTrainer(cfg, quiet=True)
    busy = [0.0]
    lag_counts = np.zeros(LAG_BINS, np.int64)  # used when the trainer's summary has no policy_lag_* of its own
    train, pop = trainer.learner.train, trainer.collector.pop_finished

    def timed_train(*a, **kw):
        t0 = time.perf_counter()
        try:
            return train(*a, **kw)
        finally:
            busy[0] += time.perf_counter() - t0

    def tagged_pop(max_episodes=None):
        episodes = pop(max_episodes)  # trained on right after, at version == trainer.updates
        for e in episodes:  # rows 0..L-1 (the bootstrap row L is never acted on)
            lag_counts[:] += np.bincount(
                np.minimum(trainer.updates - e["version"][:-1], LAG_BINS - 1), minlength=LAG_BINS
            )
        return episodes

    trainer.learner.train, trainer.collector.pop_finished = timed_train, tagged_pop
    with Ticker(label, cfg.t_max, lambda: trainer.t_env, progress_s):
        cpu0 = time.process_time()
        summary = trainer.train()
        cpu = time.process_time() - cpu0
    wall = summary["wall_s"]
    if "policy_lag_p50" in summary:
        lag = {
            "lag_p50": summary["policy_lag_p50"],
            "lag_p95": summary["policy_lag_p95"],
            "lag_max": summary["policy_lag_max"],
            "lag_source": "inline summary",
        }
    else:
        lag = {
            "lag_p50": lag_quantile(lag_counts, 0.5),
            "lag_p95": lag_quantile(lag_counts, 0.95),
            "lag_max": lag_quantile(lag_counts, 1.0),
            "lag_source": "row tags (counted here)",
        }
    return {
        "run": label,
        "workers": 0,
        "rc": 0 if not summary.get("error") else 1,
        "env_steps": summary["env_steps"],
        "wall_s": wall,
        "total_s": time.monotonic() - started,
        "env_steps_per_s": summary["env_steps"] / wall if wall > 0 else 0.0,
        "steady_steps_per_s": steady_rate(_read_jsonl(Path(summary["run_dir"]) / "metrics.jsonl")),
        "learner_busy": busy[0] / wall if wall > 0 else None,
        **lag,
        "send_lag_p50": summary.get("send_lag_p50"),
        "send_lag_max": summary.get("send_lag_max"),
        "dropped_stale": 0,
        "bytes_per_step": None,
        "bytes_source": "n/a (no wire)",
        "final_win_rate": summary.get("final_greedy_win_rate"),
        "updates": summary["updates"],
        "episodes": summary["episodes"],
        "run_dir": summary["run_dir"],
        "cpu_us_per_step": 1e6 * cpu / max(1, summary["env_steps"]),
        "worker_cpu_us_per_step": None,
        "learner_cpu_ms_per_update": None,
        "update_wall_ms": None,
    }


def run_cluster(cfg: Config, label: str, progress_s: float, estimate: dict) -> dict:
    from coma_dist.service.local_cluster import plan_cluster, train_cluster

    run_dir = Path(cfg.run_dir)
    plan = plan_cluster(cfg, cores())
    workers, worker_threads, learner_threads = plan.workers, plan.worker_threads, plan.learner_threads
    started = time.monotonic()
    with (
        Scraper(run_dir) as scraper,
        ProcSampler(workers + 1) as procs,
        Ticker(label, cfg.t_max, lambda: _trained(scraper), progress_s),
    ):
        rc, summary = train_cluster(cfg, quiet=True)
    total = time.monotonic() - started
    row = {
        "run": label,
        "workers": workers,
        "worker_threads": worker_threads,
        "learner_threads": learner_threads,
        "worker_envs": plan.worker_envs,
        "oversubscribed": plan.oversubscribed,
        "rc": rc,
        "total_s": total,
        "run_dir": str(run_dir),
        **procs.figures(),
    }
    if summary is None:
        say(f"{label}: exit status {rc} and no summary.json; see {run_dir}")
        return {
            **row,
            "env_steps": 0,
            "wall_s": None,
            "env_steps_per_s": None,
            "steady_steps_per_s": None,
            "learner_busy": None,
            "lag_p50": None,
            "lag_p95": None,
            "lag_max": None,
            "dropped_stale": None,
            "bytes_per_step": None,
            "bytes_source": "n/a",
            "final_win_rate": None,
            "worker_cpu_us_per_step": None,
            "learner_cpu_ms_per_update": None,
            "update_wall_ms": None,
        }
    wall = summary["wall_s"]
    records = _read_jsonl(run_dir / "metrics.jsonl")
    busy = sum(r.get("update_s", 0.0) for r in records if r.get("kind") == "train")
    s = scraper.last
    if s.get("env_steps_received"):
        per_step, source = s["episode_bytes"] / s["env_steps_received"], "learner /metrics"
    else:
        per_step, source = estimate["bytes_per_step"], "estimate (encoded message)"
    row.update(
        {
            "env_steps": summary["env_steps"],
            "wall_s": wall,
            "env_steps_per_s": summary["env_steps"] / wall if wall > 0 else 0.0,
            "steady_steps_per_s": steady_rate(records),
            "learner_busy": busy / wall if wall > 0 else None,
            "learner_cpu_s": summary.get("learner_cpu_s", s.get("learner_cpu_s")),
            "learner_cpu_ms_per_update": (
                1e3 * summary["learner_cpu_s"] / summary["updates"]
                if summary.get("learner_cpu_s") and summary.get("updates")
                else None
            ),
            "update_wall_ms": (
                1e3 * float(np.median([r["update_s"] for r in records if "update_s" in r]))
                if any("update_s" in r for r in records)
                else None
            ),
            "worker_cpu_us_per_step": summary.get("worker_cpu_us_per_step"),
            "lag_p50": summary.get("policy_lag_p50"),
            "lag_p95": summary.get("policy_lag_p95"),
            "lag_max": summary.get("policy_lag_max"),
            "lag_counts": summary.get("lag_counts"),
            "lag_source": "learner summary",
            "send_lag_p50": summary.get("send_lag_p50"),
            "send_lag_max": summary.get("send_lag_max"),
            "dropped_stale": summary.get("episodes_dropped_stale"),
            "bytes_per_step": per_step,
            "bytes_source": source,
            "final_win_rate": summary.get("final_greedy_win_rate"),
            "updates": summary.get("updates"),
            "episodes": summary.get("episodes"),
            "eval_env_steps": summary.get("eval_env_steps"),
            "cpu_us_per_step": (
                1e6 * (summary["learner_cpu_s"] + summary["worker_cpu_s"]) / summary["env_steps"]
                if summary.get("env_steps") and "worker_cpu_s" in summary
                else None
            ),
        }
    )
    return row


def steady_rate(records: list[dict]) -> float | None:
    """Env steps/s from the first to the last update (start-up excluded): train lines carry t_env and t_env / wall."""
    train = [r for r in records if r.get("kind") == "train" and r.get("steps_per_s")]
    if len(train) < 2:
        return None
    (t0, w0), (t1, w1) = ((r["t_env"], r["t_env"] / r["steps_per_s"]) for r in (train[0], train[-1]))
    return (t1 - t0) / (w1 - w0) if w1 > w0 else None


def _trained(scraper: Scraper) -> int | None:
    value = scraper.last.get("env_steps_trained")
    return None if value is None else int(value)


def _read_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _clean(obj):
    """NaN (a lag before any update) as null, so the JSON is strict."""
    if isinstance(obj, float) and np.isnan(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    return obj


def _fmt(value, spec: str, none: str = "n/a") -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return none
    return format(value, spec)


def print_table(args, rows: list[dict], estimate: dict) -> None:
    print(
        f"cluster_speed  map={args.map}  steps={args.steps:,}  seed={args.seed}  cores={cores()}  "
        f"overrides={' '.join(args.overrides) or '-'}"
    )
    print(
        f"encoded episodes message ({estimate['episodes_per_message']} episodes, mean length "
        f"{estimate['mean_episode_length']:.1f}): {estimate['bytes_per_message']:,.0f} bytes, "
        f"{estimate['bytes_per_step']:.0f} bytes/env step"
    )
    head = (
        f"{'run':<12}{'steps/s':>9}{'x inline':>9}{'steady/s':>10}{'x inline':>9}{'busy':>6}"
        f"{'lag p50/p95/max':>16}{'stale (share)':>15}{'B/step':>7}{'win':>6}{'wall_s':>8}{'total_s':>8}"
    )
    print(head)
    for r in rows:
        lag = "/".join(_fmt(r.get(k), ".0f") for k in ("lag_p50", "lag_p95", "lag_max"))
        stale = "n/a" if r["dropped_stale"] is None else f"{r['dropped_stale']} ({_fmt(r.get('stale_share'), '.0%')})"
        print(
            f"{r['run']:<12}{_fmt(r['env_steps_per_s'], ',.0f'):>9}{_fmt(r.get('x_inline'), '.2f'):>9}"
            f"{_fmt(r['steady_steps_per_s'], ',.0f'):>10}{_fmt(r.get('x_inline_steady'), '.2f'):>9}"
            f"{_fmt(r['learner_busy'], '.0%'):>6}{lag:>16}{stale:>15}"
            f"{_fmt(r['bytes_per_step'], '.0f'):>7}{_fmt(r['final_win_rate'], '.2f'):>6}"
            f"{_fmt(r['wall_s'], '.1f'):>8}{_fmt(r['total_s'], '.1f'):>8}"
            + ("" if r["rc"] == 0 else f"  (exit status {r['rc']})")
        )
    sources = sorted({r["bytes_source"] for r in rows if r["workers"]})
    print(
        "steps/s: trained env steps / wall_s; steady/s: first to last update (start-up excluded). "
        "busy: learner update time / wall_s (inline: time in learner.train, in a process that also simulates)."
    )
    print(
        "lag: row lag in policy versions. stale: episodes dropped for lag > cluster.max_policy_lag (share of all "
        f"episodes received). B/step: episode-socket bytes per env step, from {', '.join(sources) or 'n/a'}. "
        "win: final greedy win rate."
    )


RATIOS = (
    ("env_steps_per_s", "x_w1"),
    ("worker_cpu_us_per_step", "worker_cpu_x_w1"),
    ("learner_cpu_ms_per_update", "learner_cpu_x_w1"),
    ("cpu_us_per_step", "cpu_x_w1"),
)


def speed(args) -> int:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    root = Path(args.run_root or tempfile.mkdtemp(prefix="bench_cluster_")) / f"{args.map}_s{args.seed}_{stamp}"
    workers = [int(w) for w in args.workers.split(",") if w]
    first = load_config(None, base_overrides(args, root / "probe"))
    estimate = encoded_bytes_per_step(first, first.cluster.episodes_per_message, args.seed)
    say(f"run dirs under {root}")
    rows = []
    for rep in range(args.repeat):  # interleaved: a neighbour's burst spreads over every size, not one
        tag = f"_r{rep}" if args.repeat > 1 else ""
        if not args.no_inline:
            cfg = load_config(None, base_overrides(args, root / f"inline{tag}"))
            rows.append({**run_inline(cfg, f"inline{tag}", args.progress_s), "rep": rep})
        for n in workers:
            extra = [f"workers={n}", "cluster.metrics_port=0", "cluster.worker_metrics_port=0"]
            cfg = load_config(None, [*base_overrides(args, root / f"cluster_w{n}{tag}"), *extra])
            rows.append({**run_cluster(cfg, f"w={n}{tag}", args.progress_s, estimate), "rep": rep, "asked": n})
    add_ratios(rows)
    medians = median_ratios(rows, workers)
    if args.json:
        print(
            json.dumps(
                _clean(
                    {
                        "map": args.map,
                        "steps": args.steps,
                        "seed": args.seed,
                        "cores": cores(),
                        "overrides": args.overrides,
                        "encoded_estimate": estimate,
                        "run_root": str(root),
                        "repeat": args.repeat,
                        "results": rows,
                        "median_ratios": medians,
                    }
                )
            )
        )
    else:
        print_table(args, rows, estimate)
        print_cpu_table(rows, medians)
    return 0 if all(r["rc"] == 0 for r in rows) else 1


def add_ratios(rows: list[dict]) -> None:
    """Each run against the inline run and the workers=1 run of its own repetition (paired: same minute)."""
    for rep in {r["rep"] for r in rows}:
        mine = [r for r in rows if r["rep"] == rep]
        inline = next((r for r in mine if r["workers"] == 0), None)
        one = next((r for r in mine if r.get("asked") == 1), None)
        for r in mine:
            for key, ratio in (("env_steps_per_s", "x_inline"), ("steady_steps_per_s", "x_inline_steady")):
                base = inline[key] if inline else None
                r[ratio] = r[key] / base if base and r[key] is not None else None
            for key, ratio in RATIOS:  # cluster runs only: the inline row has its own "x inline"
                base = one.get(key) if one and "asked" in r else None
                r[ratio] = r[key] / base if base and r.get(key) is not None else None
            seen = (r.get("episodes") or 0) + (r["dropped_stale"] or 0)
            r["stale_share"] = r["dropped_stale"] / seen if seen and r["dropped_stale"] is not None else None


def median_ratios(rows: list[dict], workers: list[int]) -> dict:
    """Per cluster size: the median over the repetitions of each ratio to workers=1, and of the raw figures."""
    out = {}
    for n in workers:
        mine = [r for r in rows if r.get("asked") == n]
        fig = {}
        for key in (
            "env_steps_per_s",
            "worker_cpu_us_per_step",
            "learner_cpu_ms_per_update",
            "cpu_us_per_step",
            "dropped_stale",
            *(ratio for _, ratio in RATIOS),
        ):
            values = [r[key] for r in mine if r.get(key) is not None]
            fig[key] = float(np.median(values)) if values else None
        out[f"w={n}"] = {"runs": len(mine), **fig}
    return out


def print_cpu_table(rows: list[dict], medians: dict) -> None:
    print()
    print(
        f"{'run':<12}{'steps/s':>9}{'x w=1':>7}{'worker us/step':>15}{'x w=1':>7}{'learner ms/upd':>15}"
        f"{'x w=1':>7}{'all us/step':>12}{'x w=1':>7}{'upd wall ms':>12}{'L nvcsw/s':>10}{'W nvcsw/s':>10}"
        f"{'threads L/W':>12}{'busy L/W':>9}"
    )
    for r in rows:
        threads = f"{_fmt(r.get('learner_threads_n'), '.0f')}/{_fmt(r.get('worker_threads_n'), '.0f')}"
        busy = f"{_fmt(r.get('learner_busy_threads'), '.0f')}/{_fmt(r.get('worker_busy_threads'), '.1f')}"
        print(
            f"{r['run']:<12}{_fmt(r['env_steps_per_s'], ',.0f'):>9}{_fmt(r.get('x_w1'), '.2f'):>7}"
            f"{_fmt(r.get('worker_cpu_us_per_step'), '.1f'):>15}{_fmt(r.get('worker_cpu_x_w1'), '.2f'):>7}"
            f"{_fmt(r.get('learner_cpu_ms_per_update'), '.1f'):>15}{_fmt(r.get('learner_cpu_x_w1'), '.2f'):>7}"
            f"{_fmt(r.get('cpu_us_per_step'), '.1f'):>12}{_fmt(r.get('cpu_x_w1'), '.2f'):>7}"
            f"{_fmt(r.get('update_wall_ms'), '.1f'):>12}{_fmt(r.get('learner_nvcsw_s'), '.0f'):>10}"
            f"{_fmt(r.get('worker_nvcsw_s'), '.0f'):>10}{threads:>12}{busy:>9}"
            + ("  (more busy processes than cores)" if r.get("oversubscribed") else "")
        )
    print(
        "worker us/step: the workers' process CPU per env step they made; learner ms/upd: learner process CPU per "
        "update; all us/step: learner + workers CPU (inline: the trainer's) per trained env step. x w=1: over the "
        "workers=1 run of the same repetition. upd wall ms: median wall time of an update. nvcsw/s: involuntary "
        "context switches per second (mean per process); threads / busy (>5% of a core): from /proc."
    )
    if len({r["rep"] for r in rows}) > 1:
        print(
            f"{'median of':<12}{'runs':>5}{'steps/s':>9}{'x w=1':>7}{'worker x w=1':>13}{'learner x w=1':>14}"
            f"{'all x w=1':>10}{'stale':>7}"
        )
        for label, m in medians.items():
            print(
                f"{label:<12}{m['runs']:>5}{_fmt(m['env_steps_per_s'], ',.0f'):>9}{_fmt(m['x_w1'], '.2f'):>7}"
                f"{_fmt(m['worker_cpu_x_w1'], '.2f'):>13}{_fmt(m['learner_cpu_x_w1'], '.2f'):>14}"
                f"{_fmt(m['cpu_x_w1'], '.2f'):>10}{_fmt(m['dropped_stale'], '.0f'):>7}"
            )


# ---------------------------------------------------------------- --threads-check
def _child_env(threads: int | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    if threads:
        env.update(thread_env(threads))
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def inline_child(args) -> int:
    """Hidden mode for --threads-check: one inline run in a fresh process, its figures as JSON on stdout."""
    import torch

    from coma_dist.train.inline import train_inline

    threads = args.child_threads or torch.get_num_threads()  # 0: whatever torch picked by default
    cfg = load_config(
        None, [*base_overrides(args, Path(args.run_root)), f"torch_threads={threads}", "eval.final_episodes=8"]
    )
    summary = train_inline(cfg, quiet=True)
    print(
        json.dumps(
            {
                "env_steps": summary["env_steps"],
                "wall_s": summary["wall_s"],
                "torch_threads": threads,
                "env_steps_per_s": summary["env_steps"] / summary["wall_s"],
            }
        )
    )
    return 0


def threads_check(args) -> int:
    pinned = max(1, cores() // 2)  # trainer + neighbour add up to the cores
    root = Path(args.run_root or tempfile.mkdtemp(prefix="bench_threads_")) / time.strftime("%Y%m%d-%H%M%S")
    say(f"threads check on {cores()} cores, {args.steps:,} steps per run; run dirs under {root}")
    cases = [
        ("alone, default threads", None, False),
        ("alone, pinned", pinned, False),
        ("beside hog, default threads", None, True),
        ("beside hog, pinned", pinned, True),
    ]
    rows = []
    for i, (label, threads, hog) in enumerate(cases):
        hog_proc = None
        if hog:
            hog_argv = [sys.executable, "-c", HOG_CODE] + ([str(threads)] if threads else [])
            hog_proc = subprocess.Popen(hog_argv, env=_child_env(threads), stdout=subprocess.PIPE, text=True)
            time.sleep(1.0)  # let it reach its loop
        argv = [
            sys.executable,
            str(Path(__file__).resolve()),
            args.map,
            "--inline-child",
            "--steps",
            str(args.steps),
            "--seed",
            str(args.seed),
            "--run-root",
            str(root / f"case{i}"),
            "--child-threads",
            str(threads or 0),
            *args.overrides,
        ]
        started = time.monotonic()
        with Ticker(label, args.steps, None, args.progress_s):
            child = subprocess.run(argv, env=_child_env(threads), stdout=subprocess.PIPE, text=True)
        hog_rate = hog_threads = None
        if hog_proc is not None:
            hog_proc.terminate()
            out, _ = hog_proc.communicate(timeout=30)
            if out.split():
                hog_rate, hog_threads = float(out.split()[0]), int(out.split()[1])
        if child.returncode != 0:
            say(f"{label}: the trainer exited with status {child.returncode}")
            return 1
        res = json.loads(child.stdout.strip().splitlines()[-1])
        rows.append(
            {
                "case": label,
                "threads": threads or "default",
                "torch_threads": res["torch_threads"],
                "env_steps_per_s": res["env_steps_per_s"],
                "wall_s": res["wall_s"],
                "total_s": time.monotonic() - started,
                "hog_iters_per_s": hog_rate,
                "hog_threads": hog_threads,
            }
        )
    rows[2]["x_alone"] = rows[2]["env_steps_per_s"] / rows[0]["env_steps_per_s"]
    rows[3]["x_alone"] = rows[3]["env_steps_per_s"] / rows[1]["env_steps_per_s"]
    if args.json:
        print(json.dumps({"map": args.map, "steps": args.steps, "cores": cores(), "results": rows}))
        return 0
    print(
        f"threads check  map={args.map}  steps={args.steps:,}  cores={cores()}  "
        f"hog: an MLP training loop on 2880x160 inputs in a second process"
    )
    print(f"{'case':<30}{'torch threads':>14}{'steps/s':>9}{'x alone':>9}{'hog it/s':>10}{'hog threads':>12}")
    for r in rows:
        print(
            f"{r['case']:<30}{r['torch_threads']:>14}{r['env_steps_per_s']:>9,.0f}{_fmt(r.get('x_alone'), '.2f'):>9}"
            f"{_fmt(r['hog_iters_per_s'], '.1f', '-'):>10}{_fmt(r['hog_threads'], 'd', '-'):>12}"
        )
    print(
        "default threads: no OMP_NUM_THREADS/MKL_NUM_THREADS, torch's own default (one per core) in both "
        f"processes; pinned: {pinned} thread each (torch.set_num_threads and the env vars). "
        "x alone: beside the hog / alone with the same thread setting."
    )
    return 0


# ---------------------------------------------------------------- main
def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", nargs="?", default="3m")
    ap.add_argument("--steps", type=int, default=100_000, help="env-step budget of every run")
    ap.add_argument("--workers", default="1,2,4", help="cluster sizes to run, comma-separated")
    ap.add_argument("--repeat", type=int, default=1, help="run the sizes this many times, interleaved")
    ap.add_argument("--no-inline", action="store_true", help="cluster runs only (no inline reference run)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--run-root", default="runs/bench_cluster", help="parent of the run directories ('': a temp dir)")
    ap.add_argument("--progress-s", type=float, default=10.0, help="seconds between progress lines (stderr)")
    ap.add_argument("--threads-check", action="store_true", help="the oversubscription check instead")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--inline-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--child-threads", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("overrides", nargs="*", help="key=value config overrides for every run")
    args, extra = ap.parse_known_args()
    overrides, unknown = split_overrides(extra)
    if unknown:
        ap.error(f"unrecognized arguments: {' '.join(unknown)}")
    args.overrides += overrides
    if args.inline_child:
        return inline_child(args)
    if args.threads_check:
        return threads_check(args)
    return speed(args)


if __name__ == "__main__":
    sys.exit(main())
