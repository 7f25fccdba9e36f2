"""EPyMARL and coma-dist side by side: one algorithm on the same tasks, the same wall-clock budget, one after the other.

    python bench/peer_epymarl.py --epymarl ~/epymarl --epymarl-python ~/epymarl-venv/bin/python --budget 300
    python bench/peer_epymarl.py --epymarl ~/epymarl --epymarl-python ~/epymarl-venv/bin/python --algo qmix

``--algo`` (coma, the default; qmix; vdn) picks the algorithm on both sides: ``algo=<algo>`` for coma-dist,
``--config=<algo>`` (``src/config/algs/<algo>.yaml``) for EPyMARL. EPyMARL (github.com/uoe-agents/epymarl) is
run from its checkout with its own interpreter (a venv with its requirements, without their torch lines, and
the task packages), with its defaults for the algorithm (COMA: ten parallel env processes, n-step critic,
standardised rewards; QMIX and VDN: one env, epsilon 1 -> 0.05 over 50k steps, a 5,000-episode replay) but
its GRU agent (``--epymarl-agent rnn``, the default here: EPyMARL's QMIX and VDN files choose a feed-forward agent,
``use_rnn: False``, whose update skips the recurrence that coma-dist's and pymarl's agents run) and
its wrappers (``gymma``, ``smaclite``); coma-dist with its defaults (``coma train --inline``, or with
``--mode cluster`` the local cluster of a learner and workers). Both are evaluated on the same schedule for
the comparison (every ``--eval-interval`` env steps, by default the task's,
32 episodes, greedy), the only settings changed from either tool's defaults; each run is stopped when its
budget is spent (EPyMARL with SIGTERM, coma-dist with SIGINT, which checkpoints and writes its summary). Per
task and tool: env steps/s over the budget, the peak resident memory of its process tree, the greedy test
return (COMA: and the sampled return) at equal env steps (the last evaluation at or before the fewer steps of
the two) and at equal wall time (the last evaluation of each). Sampled, for COMA only: coma-dist's sampled
test (epsilon 0); EPyMARL's COMA trains on its sampled policy with no extra exploration and has no sampled
test, so its training return over the same window stands in. QMIX and VDN have no sampled figure: at epsilon
0 an epsilon-greedy agent is greedy (coma-dist runs with ``eval.sampled=false``), and EPyMARL's training
return (``return_mean``) is that of its epsilon-greedy exploration, not of a policy either tool tests.

Tasks (``--tasks``): lbforaging Foraging-10x10-3p-3f-v3 (limit 50), rware rware-tiny-2ag-v2 (500),
simple_spread_v3 (25; mpe2 here, pettingzoo 1.24's mpe module for EPyMARL: the same env before it moved),
SMAClite 3m (SMAC's limit 60; EPyMARL reads our shipped 3m map file through an env config this script
writes into its checkout, ``src/config/envs/smaclite_3m_coma_dist.yaml``). Writes ``report.md`` and
``report.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

SHIPPED_3M = Path(__file__).resolve().parent.parent / "coma_dist" / "envs" / "data" / "smaclite" / "3m.json"


@dataclass(frozen=True)
class Task:
    name: str
    ours: tuple[str, ...]  # coma train overrides
    theirs: tuple[str, ...]  # EPyMARL: --env-config and `with` arguments
    eval_interval: int


TASKS = {
    "lbforaging": Task(
        "Foraging-10x10-3p-3f-v3",
        ("env.name=gymnasium", "env.args.id=Foraging-10x10-3p-3f-v3"),
        ("--env-config=gymma", "with", "env_args.time_limit=50", "env_args.key=lbforaging:Foraging-10x10-3p-3f-v3"),
        25_000,
    ),
    "rware": Task(
        "rware-tiny-2ag-v2",
        ("env.name=gymnasium", "env.args.id=rware-tiny-2ag-v2"),
        ("--env-config=gymma", "with", "env_args.time_limit=500", "env_args.key=rware:rware-tiny-2ag-v2"),
        25_000,
    ),
    "mpe": Task(
        "simple_spread_v3",
        ("env.name=pettingzoo", "env.args.id=mpe2.simple_spread_v3"),
        ("--env-config=gymma", "with", "env_args.time_limit=25", "env_args.key=pz-mpe-simple-spread-v3"),
        25_000,
    ),
    "smaclite": Task(
        "SMAClite 3m",
        ("env.name=smaclite", "env.map=3m"),
        ("--env-config=smaclite_3m_coma_dist", "with", "env_args.time_limit=60"),
        5_000,
    ),
}
SMACLITE_3M_CONFIG = "smaclite_3m_coma_dist.yaml"  # written into EPyMARL's src/config/envs/ (see write_env_config)
ALGOS = ("coma", "qmix", "vdn")  # in both tools under these names (EPyMARL: src/config/algs/<algo>.yaml)
VALUE_ALGOS = ("qmix", "vdn")  # epsilon-greedy: greedy at test time, so no sampled return to report


def write_env_config(checkout: Path) -> None:
    """EPyMARL's smaclite env config with our 3m map file: sacred refuses a new key (``map_file``) on the
    command line, so it goes into a config file beside EPyMARL's own ``smaclite.yaml``."""
    import yaml

    config = yaml.safe_load((checkout / "src" / "config" / "envs" / "smaclite.yaml").read_text())
    config["env_args"].update({"map_name": "custom", "map_file": str(SHIPPED_3M)})
    (checkout / "src" / "config" / "envs" / SMACLITE_3M_CONFIG).write_text(yaml.safe_dump(config))


def tree_rss(pid: int) -> int:
    """Resident bytes of a process and all its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            children.setdefault(int(fields[1]), []).append(int(entry.name))
            rss[int(entry.name)] = int(fields[21]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, IndexError, ValueError):
            continue
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo += children.get(p, [])
    return total


def run_for(cmd: list[str], cwd: Path, budget: float, stop_signal: int, log: Path) -> dict:
    """Run ``cmd`` for ``budget`` seconds, then ``stop_signal`` (and a kill if it lingers); peak memory, wall."""
    start = time.monotonic()
    with log.open("w") as out:
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        peak = 0
        while proc.poll() is None and time.monotonic() - start < budget:
            peak = max(peak, tree_rss(proc.pid))
            time.sleep(1.0)
        stopped = time.monotonic() - start
        if proc.poll() is None:
            os.killpg(proc.pid, stop_signal)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=120)
        with contextlib.suppress(ProcessLookupError):  # env workers that outlive their leader (EPyMARL's on
            os.killpg(proc.pid, signal.SIGKILL)  # PettingZoo did) would take CPU from the next run
        proc.wait()
    return {"wall_s": stopped, "peak_rss_bytes": peak, "returncode": proc.returncode}


def ours(task: Task, algo: str, budget: float, interval: int, work: Path, mode: str, python: str) -> dict:
    """coma-dist inline or as a local cluster (learner + workers sized to the cores); the sampled test only
    where it differs from the greedy one (not epsilon-greedy)."""
    run_dir = work / "ours"
    cmd = [
        python,
        "-m",
        "coma_dist.cli",
        "train",
        *(["--inline"] if mode == "inline" else []),
        "--quiet",
        *task.ours,
        f"algo={algo}",
        "t_max=100000000",
        f"eval.interval={interval}",
        "eval.episodes=32",
        f"eval.sampled={str(algo not in VALUE_ALGOS).lower()}",
        "eval.greedy=true",
        f"run_dir={run_dir}",
    ]
    stats = run_for(cmd, Path.cwd(), budget, signal.SIGINT, work / "ours.log")
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line]
    evals = [r for r in records if r.get("kind") == "eval" and not r.get("final")]
    curve = [(r["t_env"], r["greedy_return"], r.get("sampled_return")) for r in evals]
    steps = max((r.get("t_env", 0) for r in records), default=0)
    return {**stats, "env_steps": steps, "curve": curve}


def theirs(
    task: Task, algo: str, budget: float, interval: int, work: Path, checkout: Path, python: str, agent: str = "rnn"
) -> dict:
    """EPyMARL's main.py; its curve from the sacred observer's info.json (the same keys for every algorithm).
    ``agent``: 'rnn' runs its GRU agent (``use_rnn=True``), the network coma-dist trains; 'default' keeps the
    algorithm file's (EPyMARL's QMIX and VDN: a feed-forward agent, ``use_rnn: False``)."""
    results = checkout / "results" / "sacred"  # where EPyMARL's sacred observer writes, whatever the options
    before = set(results.glob("*/*/*/info.json"))
    cmd = [
        python,
        "src/main.py",
        f"--config={algo}",
        *task.theirs,
        "t_max=100000000",
        "use_cuda=False",
        f"test_interval={interval}",
        "test_nepisode=32",
        "test_greedy=True",
        "save_model=False",
        *(["use_rnn=True"] if agent == "rnn" else []),
    ]
    stats = run_for(cmd, checkout, budget, signal.SIGTERM, work / "epymarl.log")
    info_files = sorted(set(results.glob("*/*/*/info.json")) - before, key=lambda p: p.stat().st_mtime)
    if not info_files:
        raise RuntimeError(f"EPyMARL wrote no new info.json under {results}; see {work / 'epymarl.log'}")
    info = json.loads(info_files[-1].read_text())
    tests, train = series(info, "test_return_mean"), series(info, "return_mean")
    curve = []
    for t, greedy in tests:  # COMA's sampled stand-in: the training return logged nearest before the test
        before = [r for s, r in train if s <= t]
        curve.append((t, greedy, before[-1] if before and algo not in VALUE_ALGOS else None))
    steps = max([t for t, _ in train] + [t for t, _ in tests] + [0])
    return {**stats, "env_steps": steps, "curve": curve}


def series(info: dict, key: str) -> list[tuple[int, float]]:
    """(t_env, value) of one of EPyMARL's logged stats; sacred writes numpy scalars as {"py/object", "value"}."""
    values = [v["value"] if isinstance(v, dict) else v for v in info.get(key, [])]
    return list(zip(info.get(f"{key}_T", []), values, strict=False))


def at_steps(curve: list, steps: int) -> tuple | None:
    points = [p for p in curve if p[0] <= steps]
    return points[-1] if points else None


def fmt(point: tuple | None, sampled: bool = True) -> str:
    """Greedy / sampled return of an evaluation; greedy alone where the algorithm has no sampled figure."""
    if point is None:
        return "no evaluation yet"
    if not sampled:
        return f"{point[1]:.3f} (at {point[0]:,})"
    second = f"{point[2]:.3f}" if point[2] is not None else "n/a"
    return f"{point[1]:.3f} / {second} (at {point[0]:,})"


def table(results: dict, algo: str = "coma") -> str:
    sampled = algo not in VALUE_ALGOS
    returns = "greedy / sampled return" if sampled else "greedy return"
    lines = [
        f"| task | tool | env steps/s | peak memory | {returns} at equal env steps | at equal wall time |",
        "|" + " --- |" * 6,
    ]
    for key, pair in results.items():
        fewer = min(pair["coma-dist"]["env_steps"], pair["EPyMARL"]["env_steps"])
        for tool, r in pair.items():
            lines.append(
                f"| {TASKS[key].name} | {tool} | {r['env_steps'] / r['wall_s']:,.0f} | "
                f"{r['peak_rss_bytes'] / 2**20:,.0f} MiB | {fmt(at_steps(r['curve'], fewer), sampled)} | "
                f"{fmt(r['curve'][-1] if r['curve'] else None, sampled)} |"
            )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epymarl", type=Path, required=True, help="a checkout of EPyMARL")
    ap.add_argument("--epymarl-python", required=True, help="the interpreter of EPyMARL's venv")
    ap.add_argument("--budget", type=float, default=300.0, help="wall-clock seconds per tool and task")
    ap.add_argument("--algo", choices=ALGOS, default="coma", help="the algorithm, on both sides")
    ap.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated subset of {','.join(TASKS)}")
    ap.add_argument("--eval-interval", type=int, help="env steps between evaluations (default: the task's)")
    ap.add_argument("--mode", choices=("inline", "cluster"), default="inline", help="how coma-dist runs")
    ap.add_argument(
        "--ours-python", default=sys.executable, help="coma-dist's interpreter (SMAClite: a venv that has it)"
    )
    ap.add_argument(
        "--epymarl-agent",
        choices=("rnn", "default"),
        default="rnn",
        help="EPyMARL's agent network: rnn (use_rnn=True: a GRU, as coma-dist's) or its algorithm file's default "
        "(QMIX and VDN: feed-forward)",
    )
    ap.add_argument("--out", type=Path, default=Path("runs/peer_epymarl"))
    args = ap.parse_args()
    if not (args.epymarl / "src" / "main.py").is_file():
        ap.error(f"{args.epymarl}: no src/main.py (expected a checkout of EPyMARL)")
    if not (args.epymarl / "src" / "config" / "algs" / f"{args.algo}.yaml").is_file():
        ap.error(f"{args.epymarl}: no src/config/algs/{args.algo}.yaml (this EPyMARL has no {args.algo})")
    keys = args.tasks.split(",")
    if unknown := [k for k in keys if k not in TASKS]:
        ap.error(f"--tasks: unknown {','.join(unknown)} (choose from {','.join(TASKS)})")
    if args.eval_interval is not None and args.eval_interval <= 0:
        ap.error(f"--eval-interval must be > 0, got {args.eval_interval}")
    args.out.mkdir(parents=True, exist_ok=True)
    write_env_config(args.epymarl)
    results = {}
    for key in keys:
        task = TASKS[key]
        interval = args.eval_interval or task.eval_interval
        work = Path(tempfile.mkdtemp(prefix=f"peer_{args.algo}_{key}_", dir=args.out))
        say = f"peer_epymarl: {args.algo} on {task.name}:"
        print(f"{say} coma-dist for {args.budget:.0f} s", file=sys.stderr, flush=True)
        mine = ours(task, args.algo, args.budget, interval, work, args.mode, args.ours_python)
        print(f"{say} EPyMARL for {args.budget:.0f} s", file=sys.stderr, flush=True)
        other = theirs(
            task, args.algo, args.budget, interval, work, args.epymarl, args.epymarl_python, args.epymarl_agent
        )
        setting = {"algo": args.algo, "eval_interval": interval}  # in each tool's row: report.json keeps its shape
        other["agent"] = args.epymarl_agent
        mine["mode"] = args.mode
        results[key] = {"coma-dist": {**mine, **setting}, "EPyMARL": {**other, **setting}}
        (args.out / "report.json").write_text(json.dumps(results, indent=2) + "\n")
    text = table(results, args.algo) + (
        f"\n\n{args.algo.upper()} (coma-dist {args.mode}), budget {args.budget:.0f} s per tool and task, one after "
        "the other on this machine; returns are each env's team return per episode.\n"
    )
    (args.out / "report.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
