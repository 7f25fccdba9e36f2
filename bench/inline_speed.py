"""Inline trainer throughput of this checkout against a base commit, side by side.

    .venv/bin/python bench/inline_speed.py                          # vs e931137, 3m, 60k steps, 3 rounds
    .venv/bin/python bench/inline_speed.py --base HEAD~1 --rounds 5 --threads 1 2 --json

The base is checked out into a temporary ``git worktree``; both trees run with this checkout's
virtual environment, each run in a fresh process (``coma train --inline --json``) with the same
config: evaluations and checkpoints off, so the figure is the training loop alone (collection +
updates; the final evaluation runs after the clock stops). A round runs the base and this tree
once each, alternating which goes first, so a slow spell of a shared machine hits both. Reported:
env steps/s and updates of every run, and the ratio of the medians (this / base). The default
base, e931137, is the commit before loop-resolved combat (docs/simulator.md), against which
issue #8 asks for >= 0.95. Keep the machine otherwise idle: both cores matter at 2 threads.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from coma_dist.service.process import thread_env

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BASE = "e931137"
CHILD = "import sys; from coma_dist.cli import main; sys.exit(main())"


def child_env(tree: Path, threads: int) -> dict[str, str]:
    """This tree first on the path (ahead of the editable install), BLAS/OpenMP pinned like torch."""
    return {**os.environ, "PYTHONPATH": str(tree), **thread_env(threads)}


def check_tree(tree: Path) -> None:
    """Fail loudly if ``coma_dist`` would be imported from somewhere else than ``tree``."""
    out = subprocess.run(
        [sys.executable, "-c", "import coma_dist; print(coma_dist.__file__)"],
        cwd=tree,
        env=child_env(tree, 1),
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not Path(out).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(f"{tree}: coma_dist resolves to {out}, not to this tree")


def run_once(tree: Path, args: argparse.Namespace, threads: int, run_dir: Path) -> dict:
    overrides = [
        f"t_max={args.steps}",
        f"seed={args.seed}",
        f"torch_threads={threads}",
        "eval.interval=0",
        "eval.final_episodes=32",
        "logging.checkpoint_interval=0",
        f"run_dir={run_dir}",
        *args.overrides,
    ]
    cmd = [
        sys.executable,
        "-c",
        CHILD,
        "train",
        f"configs/{args.map}.yaml",
        *overrides,
        "--inline",
        "--quiet",
        "--json",
    ]
    done = subprocess.run(cmd, cwd=tree, env=child_env(tree, threads), capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{tree}: `coma train` failed ({done.returncode}):\n{done.stderr[-2000:]}")
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    return {
        "env_steps_per_s": summary["env_steps_per_s"],
        "updates": summary["updates"],
        "env_steps": summary["env_steps"],
        "wall_s": summary["wall_s"],
    }


def compare(trees: dict[str, Path], args: argparse.Namespace, threads: int, scratch: Path) -> dict:
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    for r in range(args.rounds):
        order = list(trees) if r % 2 == 0 else list(trees)[::-1]
        for name in order:
            result = run_once(trees[name], args, threads, scratch / f"{name}_t{threads}_r{r}")
            runs[name].append(result)
            print(
                f"  threads {threads} round {r + 1}/{args.rounds} {name:>4}: {result['env_steps_per_s']:8,.0f} "
                f"env steps/s, {result['updates']} updates",
                file=sys.stderr,
                flush=True,
            )
    median = {name: statistics.median(x["env_steps_per_s"] for x in rs) for name, rs in runs.items()}
    return {
        "threads": threads,
        "runs": runs,
        "median_env_steps_per_s": median,
        "ratio_this_vs_base": median["this"] / median["base"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=DEFAULT_BASE, help="commit to compare against (default: %(default)s)")
    ap.add_argument("--map", default="3m", help="experiment file configs/MAP.yaml (in both trees)")
    ap.add_argument("--steps", type=int, default=60_000, help="env steps per run")
    ap.add_argument("--rounds", type=int, default=3, help="runs of each tree per thread count")
    ap.add_argument("--threads", type=int, nargs="+", default=[2], help="torch_threads values to measure")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("overrides", nargs="*", help="key=value overrides for both trees")
    args = ap.parse_args()
    base_rev = subprocess.run(["git", "rev-parse", "--short", args.base], cwd=ROOT, capture_output=True, text=True)
    if base_rev.returncode != 0:
        ap.error(f"--base {args.base!r} is not a commit of this repository")
    with tempfile.TemporaryDirectory(prefix="inline_speed_") as tmp:
        scratch = Path(tmp)
        base_tree = scratch / "base"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(base_tree), args.base], cwd=ROOT, check=True)
        try:
            trees = {"base": base_tree, "this": ROOT}
            for tree in trees.values():
                check_tree(tree)
            results = [compare(trees, args, threads, scratch) for threads in args.threads]
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base_tree)], cwd=ROOT, check=False)
    report = {
        "base": base_rev.stdout.strip(),
        "map": args.map,
        "steps": args.steps,
        "rounds": args.rounds,
        "results": results,
    }
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"inline trainer, {args.map}, {args.steps:,} env steps per run, {args.rounds} rounds; base {report['base']}")
    print(f"{'threads':>7} {'base steps/s':>13} {'this steps/s':>13} {'this/base':>10} {'updates base/this':>18}")
    for res in results:
        m, runs = res["median_env_steps_per_s"], res["runs"]
        updates = f"{runs['base'][0]['updates']}/{runs['this'][0]['updates']}"
        print(
            f"{res['threads']:>7} {m['base']:>13,.0f} {m['this']:>13,.0f} {res['ratio_this_vs_base']:>10.3f} "
            f"{updates:>18}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
