"""Scale-out of the local cluster on a latency env: env steps/s as workers are added, and what saturates.

    .venv/bin/python bench/scale_out.py [--map 3m] [--workers 1 2 4 8 16 32] [--latency-ms 20] [--envs 8]
                                        [--seconds 30] [--json] [key=value ...]

Each worker steps ``--envs`` battles of our simulator, and every batched step also waits
``--latency-ms`` (``env.latency_ms``: a game process's step), so one worker can make at most
``envs * 1000 / latency_ms`` env steps/s whatever the CPU, and N workers N times that: the
plumbing (credit, wire, learner) is what the curve measures, not the simulator's speed. One
cluster at a time (``coma train`` as a child process, learner and workers as its children),
each for ``--seconds`` of steady state after every worker has joined, then stopped with
SIGINT (the learner checkpoints and writes its summary). Per worker count:

* env steps/s over the window (train records of metrics.jsonl), and the efficiency against
  linear (``N x`` the 1-worker figure of this invocation; also the ideal ``N * envs * 1000 /
  latency_ms``);
* learner busy: the share of the window spent in updates (``update_s`` of the train records);
* cores busy: CPU seconds of every process of the cluster over the window (``/proc``), per
  wall second: near the machine's cores, the CPU is what saturates;
* policy lag p50 / p95 (rows, versions; the learner's summary) and the stale-drop share;
* the CPU each worker spends per env step outside the env over the window (the workers'
  heartbeats, summed by the learner's ``coma_learner_worker_seconds{kind}`` /
  ``coma_learner_worker_env_steps``: process CPU minus the CPU inside the env's calls, over
  their env steps), and the total with the env: with the learner's share, these set the CPU
  ceiling, about ``cores / (CPU per env step)`` env steps/s;
* the share of the window the workers did not step for want of credit or for a held-back send;
* the mean batch size (``learner.max_batch_episodes`` lets it grow with the data on offer).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from coma_dist.service.process import cores  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def tree_cpu_s(root_pid: int) -> float:
    """CPU seconds (user + system) of ``root_pid`` and all its live descendants, from /proc."""
    parents: dict[int, int] = {}
    ticks: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(entry)] = int(fields[1])
        ticks[int(entry)] = int(fields[11]) + int(fields[12])
    tree, frontier = {root_pid}, [root_pid]
    while frontier:
        pid = frontier.pop()
        kids = [p for p, parent in parents.items() if parent == pid and p not in tree]
        tree.update(kids)
        frontier.extend(kids)
    return sum(ticks.get(p, 0) for p in tree) / CLK_TCK


def worker_figures(run_dir: Path) -> dict[str, float]:
    """The learner's worker totals (``coma_learner_worker_seconds{kind}``, ``..._env_steps``) from its /metrics."""
    from prometheus_client.parser import text_string_to_metric_families

    port = json.loads((run_dir / "endpoints.json").read_text())["metrics_port"]
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as reply:
        text = reply.read().decode()
    out = {}
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == "coma_learner_worker_seconds":
                out[sample.labels["kind"]] = sample.value
            elif sample.name == "coma_learner_worker_env_steps":
                out["env_steps"] = sample.value
    return out


def read_train(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # being written
            continue
        if record.get("kind") == "train" and "wall_s" in record:
            out.append(record)
    return out


def run_one(workers: int, args: argparse.Namespace, overrides: list[str], root: Path) -> dict:
    run_dir = root / f"w{workers}"
    argv = [
        sys.executable,
        "-m",
        "coma_dist.cli",
        "train",
        args.config,
        f"env.map={args.map}",
        f"workers={workers}",
        f"cluster.worker_envs={args.envs}",
        f"env.latency_ms={args.latency_ms}",
        "eval.interval=0",
        "eval.final_episodes=8",
        "logging.checkpoint_interval=0",
        "t_max=1000000000",
        "cluster.metrics_port=0",
        "cluster.worker_metrics_port=0",
        f"run_dir={run_dir}",
        *overrides,
    ]
    log = (root / f"w{workers}.log").open("w")
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=ROOT)
    metrics = run_dir / "metrics.jsonl"
    deadline = time.monotonic() + 120 + 3 * workers
    try:
        while time.monotonic() < deadline:  # warm-up: every worker has joined, then a few updates more
            train = read_train(metrics)
            if train and train[-1]["workers"] >= workers:
                break
            if proc.poll() is not None:
                raise RuntimeError(f"the cluster exited with {proc.returncode}; see {log.name}")
            time.sleep(0.5)
        else:
            raise RuntimeError(f"not all {workers} workers joined in time; see {log.name}")
        time.sleep(args.warmup)
        start_records, cpu0, t0 = len(read_train(metrics)), tree_cpu_s(proc.pid), time.monotonic()
        w0 = worker_figures(run_dir)
        time.sleep(args.seconds)
        window = read_train(metrics)[start_records:]
        cpu1, t1 = tree_cpu_s(proc.pid), time.monotonic()
        w1 = worker_figures(run_dir)
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()
    if len(window) < 2:
        raise RuntimeError(f"{workers} workers: fewer than 2 updates in the window; see {log.name}")
    first, last = window[0], window[-1]
    span = last["wall_s"] - first["wall_s"]
    summary = json.loads((run_dir / "summary.json").read_text())
    accepted = summary["episodes"] + summary["episodes_dropped_stale"]
    d = {k: w1[k] - w0[k] for k in w1}  # the workers' own figures over the window (their heartbeats)
    steps, wall = max(d["env_steps"], 1.0), t1 - t0
    return {
        "workers": workers,
        "env_steps_per_s": (last["t_env"] - first["t_env"]) / span,
        "ideal_env_steps_per_s": workers * args.envs * 1000.0 / args.latency_ms,
        "learner_busy": sum(r["update_s"] for r in window[1:]) / span,
        "cores_busy": (cpu1 - cpu0) / (t1 - t0),
        "updates_per_s": (len(window) - 1) / span,
        "batch_episodes_mean": sum(r["batch_episodes"] for r in window) / len(window),
        "policy_lag_p50": summary["policy_lag_p50"],
        "policy_lag_p95": summary["policy_lag_p95"],
        "stale_share": summary["episodes_dropped_stale"] / max(accepted, 1),
        "worker_cpu_us_per_step": 1e6 * d["cpu"] / steps,
        "worker_cpu_us_per_step_outside_env": 1e6 * (d["cpu"] - d["env_cpu"]) / steps,
        "train_win_rate_last": last["train_win_rate"],
        "worker_credit_wait_share": d["credit_wait"] / (workers * wall),
        "worker_send_wait_share": d["send_wait"] / (workers * wall),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/3m.yaml")
    ap.add_argument("--map", default="3m")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32])
    ap.add_argument("--latency-ms", type=float, default=20.0)
    ap.add_argument("--envs", type=int, default=8, help="battles per worker")
    ap.add_argument("--seconds", type=float, default=30.0, help="measured window per worker count")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds after the last worker joined")
    ap.add_argument("--out", default="", help="keep the run directories here (default: a temp dir)")
    ap.add_argument("--json", action="store_true")
    args, extra = ap.parse_known_args()
    bad = [x for x in extra if "=" not in x]
    if bad:
        ap.error(f"unrecognized arguments: {' '.join(bad)}")
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="scale_out_"))
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in args.workers:
        row = run_one(n, args, extra, root)
        base = rows[0] if rows else row
        row["efficiency"] = row["env_steps_per_s"] / (base["env_steps_per_s"] * n / base["workers"])
        rows.append(row)
        if not args.json:
            print(
                f"{n:3d} workers: {row['env_steps_per_s']:8,.0f} env steps/s "
                f"(ideal {row['ideal_env_steps_per_s']:,.0f}) "
                f"| efficiency {row['efficiency']:.2f} | learner busy {row['learner_busy']:.2f} "
                f"| cores busy {row['cores_busy']:.2f}/{cores()} | lag p50 {row['policy_lag_p50']:.0f} "
                f"p95 {row['policy_lag_p95']:.0f} | stale {100 * row['stale_share']:.1f}% "
                f"| worker CPU/step {row['worker_cpu_us_per_step_outside_env']:.0f} us outside env "
                f"({row['worker_cpu_us_per_step']:.0f} total) | batch {row['batch_episodes_mean']:.0f} "
                f"| workers waiting for credit {100 * row['worker_credit_wait_share']:.0f}%, "
                f"on the socket {100 * row['worker_send_wait_share']:.0f}%",
                flush=True,
            )
    if args.json:
        print(json.dumps({"latency_ms": args.latency_ms, "envs": args.envs, "cores": cores(), "rows": rows}, indent=1))
    else:
        print(f"run directories and logs: {root}")


if __name__ == "__main__":
    main()
