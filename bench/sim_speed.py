"""Simulator speed: env and agent steps per second, split by phase, so the next optimisation is obvious.

Runs every (map, B) configuration in one process on one thread (BLAS/OpenMP threads are pinned
to 1 before numpy loads, so figures are per core and comparable between machines). Actions are
uniform random *available* actions drawn from the mask the timed ``get_avail_actions`` produced,
and their cost is reported apart. Also reports the memory of a large batch and how the per-step
cost grows with the number of units against the quadratic (pairwise) expectation.

    .venv/bin/python bench/sim_speed.py                      # 3m, 2s3z, MMM, 27m_vs_30m x B = 1, 64, 1024
    .venv/bin/python bench/sim_speed.py --maps 3m --envs 1 64 --steps 50 --json
    .venv/bin/python bench/sim_speed.py --maps 3m 27m_vs_30m --envs 1024 256 --pairs --base HEAD~1  # vs a revision
    .venv/bin/python bench/sim_speed.py --maps 3m --envs 1024 --base HEAD --set attack_windup=sc2  # a rule's cost

``--base REV`` times a ``git archive`` copy of revision REV against this tree, each configuration
in fresh subprocesses taking turns (``--rounds`` each, best of), and reports the time ratios.
"""

from __future__ import annotations

import os

for _var in (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "BLIS_NUM_THREADS",
):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from dataclasses import fields  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import numpy as np  # noqa: E402

from coma_dist.sim.bench import FEATURE_PHASES, StepTiming, random_valid_chooser, time_steps  # noqa: E402
from coma_dist.sim.engine import BatchedSim  # noqa: E402

DEFAULT_MAPS = ("3m", "2s3z", "MMM", "27m_vs_30m")
DEFAULT_ENVS = (1, 64, 1024)
TABLE_PHASES = (*BatchedSim.PHASES, "step_other", *FEATURE_PHASES)


def log(message: str) -> None:
    """Progress goes to stderr so ``--json`` leaves stdout with one object."""
    print(message, file=sys.stderr, flush=True)


def steps_for(n_envs: int, steps: int | None) -> int:
    """Enough batched steps for a stable figure without making B=1024 take minutes."""
    if steps is not None:
        return steps
    return 2000 if n_envs == 1 else 300 if n_envs <= 64 else 60


def measure(map_name: str, n_envs: int, steps: int, seed: int, options: dict | None = None) -> StepTiming:
    sim = BatchedSim(map_name, n_envs=n_envs, seed=seed, **(options or {}))
    timing = time_steps(sim, random_valid_chooser(seed), steps)
    timing.extra["n_units"] = int(sim.n_agents + sim.n_enemies)
    return timing


def base_ratios(
    rev: str, configs: list[tuple[str, int]], steps: int | None, seed: int, rounds: int, sets: list[str]
) -> list[dict]:
    """Step + features time of this tree (with the ``--set`` options) over revision ``rev``'s (without them),
    per (map, B): fresh subprocesses taking turns."""
    root = Path(__file__).resolve().parents[1]
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(root), "archive", rev], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        trees = {"base": Path(tmp), "head": root}
        for map_name, n_envs in configs:
            best = {name: float("inf") for name in trees}
            for _ in range(rounds):
                for name, tree in trees.items():
                    cmd = [
                        sys.executable,
                        str(tree / "bench" / "sim_speed.py"),
                        "--maps",
                        map_name,
                        "--envs",
                        str(n_envs),
                        "--seed",
                        str(seed),
                        "--steps",
                        str(steps_for(n_envs, steps)),
                        "--no-memory",
                        "--json",
                        *(f"--set={kv}" for kv in (sets if name == "head" else [])),
                    ]
                    run = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=tree)
                    best[name] = min(best[name], json.loads(run.stdout)["results"][0]["step_us"])
            out.append(
                {
                    "map": map_name,
                    "n_envs": n_envs,
                    "base_us": best["base"],
                    "head_us": best["head"],
                    "time_ratio": best["head"] / best["base"],
                }
            )
            log(
                f"{map_name} B={n_envs}: {best['head']:.1f} us against {rev}'s {best['base']:.1f} us "
                f"= {best['head'] / best['base']:.3f}x the time"
            )
    return out


def array_bytes(record: Any) -> int:
    """Sum of nbytes of the numpy arrays held by a dataclass record."""
    return sum(v.nbytes for f in fields(record) if isinstance(v := getattr(record, f.name), np.ndarray))


def memory_report(map_name: str, n_envs: int, seed: int) -> dict[str, float]:
    """State + tables bytes of a B-battle sim, and the peak Python-traced allocation of one step."""
    sim = BatchedSim(map_name, n_envs=n_envs, seed=seed)
    choose = random_valid_chooser(seed)
    sim.reset()
    actions = choose(sim.get_avail_actions())
    sim.step(actions)  # warm caches outside the trace
    actions = choose(sim.get_avail_actions())
    tracemalloc.start()
    tracemalloc.reset_peak()
    base, _ = tracemalloc.get_traced_memory()
    sim.step(actions)
    _, step_peak = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    sim.get_obs()
    sim.get_state()
    sim.get_avail_actions()
    _, feature_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    mb = 1.0 / 2**20
    return {
        "map": map_name,
        "n_envs": n_envs,
        "state_mb": array_bytes(sim.state) * mb,
        "tables_mb": array_bytes(sim.tables) * mb,
        "step_peak_mb": (step_peak - base) * mb,
        "features_peak_mb": (feature_peak - base) * mb,
    }


def numpy_baseline() -> dict[str, float]:
    """This machine's numpy in the same process: per-call overhead and a big pairwise-sized add.

    A B=1 step costs about (its numpy calls) x (call overhead); a B=1024 step on a big map is
    bound by array sizes like [1024, 57, 57]. Dividing by these makes runs on two machines comparable.
    """
    small, big = np.ones((1, 6, 6), np.float32), np.ones((1024, 57, 57), np.float32)
    out_small, out_big = np.empty_like(small), np.empty_like(big)
    clock = time.perf_counter
    reps = 20000
    t0 = clock()
    for _ in range(reps):
        np.add(small, small, out=out_small)
    t1 = clock()
    for _ in range(50):
        np.add(big, big, out=out_big)
    t2 = clock()
    return {"small_op_us": 1e6 * (t1 - t0) / reps, "pairwise_add_us": 1e6 * (t2 - t1) / 50}


def print_table(results: list[StepTiming]) -> None:
    head = f"{'map':<11} {'B':>5} {'env st/s':>10} {'agent st/s':>11} {'ms/step':>8} {'us/env':>7}"
    head += "".join(f" {p[:8]:>8}" for p in TABLE_PHASES)
    print(head)
    print("-" * len(head))
    for r in results:
        pct = r.phase_pct()
        line = f"{r.map_name:<11} {r.n_envs:>5}"
        line += f" {r.env_steps_per_s:>10.0f} {r.agent_steps_per_s:>11.0f}"
        line += f" {r.step_us / 1000:>8.3f} {r.step_us / r.n_envs:>7.2f}"
        line += "".join(f" {pct.get(p, 0.0):>7.1f}%" for p in TABLE_PHASES)
        print(line)
    print("(phase columns: % of the timed env work = step + obs/state/avail; policy and reset excluded)")


def scaling_report(results: list[StepTiming], small: str = "3m", large: str = "27m_vs_30m") -> dict | None:
    """Per-env step cost of the large map over the small one, at the largest B both ran."""
    by_key = {(r.map_name, r.n_envs): r for r in results}
    shared = sorted({b for m, b in by_key if m == small} & {b for m, b in by_key if m == large})
    if not shared:
        return None
    b = shared[-1]
    s, big = by_key[(small, b)], by_key[(large, b)]
    u_small, u_large = s.extra["n_units"], big.extra["n_units"]
    return {
        "n_envs": b,
        "measured_ratio": big.step_us / s.step_us,
        "quadratic_ratio": (u_large / u_small) ** 2,
        "linear_ratio": u_large / u_small,
        "units": [u_small, u_large],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", nargs="+", default=list(DEFAULT_MAPS))
    parser.add_argument("--envs", nargs="+", type=int, default=list(DEFAULT_ENVS))
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="batched steps per configuration (default: 2000 for B=1, 300 for B<=64, 60 above)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--memory-map", default="27m_vs_30m")
    parser.add_argument("--memory-envs", type=int, default=1024)
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--base", metavar="REV", help="also time git revision REV and report head / base ratios")
    parser.add_argument("--rounds", type=int, default=3, help="with --base: subprocess runs per tree (best of)")
    parser.add_argument(
        "--pairs",
        action="store_true",
        help="--maps and --envs pair up (3m 27m_vs_30m with 1024 256) instead of crossing",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a simulator option for this tree's runs (with --base: the base runs without; --base HEAD: its cost)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = parser.parse_args(argv)
    options = dict(kv.split("=", 1) for kv in args.set)

    configs = (
        list(zip(args.maps, args.envs, strict=True)) if args.pairs else [(m, b) for m in args.maps for b in args.envs]
    )
    if args.base:
        ratios = base_ratios(args.base, configs, args.steps, args.seed, args.rounds, args.set)
        if args.json:
            print(json.dumps({"base": args.base, "ratios": ratios}))
        return 0
    start = time.perf_counter()
    results: list[StepTiming] = []
    for map_name, n_envs in configs:
        steps = steps_for(n_envs, args.steps)
        t0 = time.perf_counter()
        r = measure(map_name, n_envs, steps, args.seed, options)
        results.append(r)
        log(
            f"[{len(results)}/{len(configs)}] {map_name} B={n_envs} steps={steps}: "
            f"{r.env_steps_per_s:,.0f} env steps/s, {r.agent_steps_per_s:,.0f} agent steps/s "
            f"({time.perf_counter() - t0:.1f}s)"
        )
    memory = None
    if not args.no_memory:
        log(f"memory: {args.memory_map} B={args.memory_envs}")
        memory = memory_report(args.memory_map, args.memory_envs, args.seed)
    scaling = scaling_report(results)
    baseline = numpy_baseline()
    meta = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "processor": platform.processor(),
        "threads": 1,
        "numpy_baseline": baseline,
        "total_s": time.perf_counter() - start,
    }

    if args.json:
        print(
            json.dumps({"meta": meta, "results": [r.as_dict() for r in results], "memory": memory, "scaling": scaling})
        )
        return 0
    print_table(results)
    print()
    print("policy (random valid actions) and reset time, excluded above:")
    for r in results:
        print(
            f"  {r.map_name:<11} B={r.n_envs:<5} policy {1e6 * r.policy_s / r.steps:9.1f} us/step   "
            f"reset {1e6 * r.reset_s / r.steps:9.1f} us/step   episodes finished {r.episodes}"
        )
    if memory:
        print()
        print(
            f"memory {memory['map']} B={memory['n_envs']}: state {memory['state_mb']:.2f} MB, "
            f"tables {memory['tables_mb']:.3f} MB, step peak (tracemalloc) {memory['step_peak_mb']:.1f} MB, "
            f"obs+state+avail peak {memory['features_peak_mb']:.1f} MB"
        )
    if scaling:
        u_small, u_large = scaling["units"]
        print()
        print(
            f"scaling at B={scaling['n_envs']}: cost per step 27m_vs_30m / 3m = {scaling['measured_ratio']:.1f}"
            f"   vs ({u_large}/{u_small})^2 = {scaling['quadratic_ratio']:.1f} "
            f"(linear {u_large}/{u_small} = {scaling['linear_ratio']:.1f})"
        )
    small_op = baseline["small_op_us"]
    print()
    print(
        f"numpy baseline (same process): {small_op:.2f} us per tiny ufunc call, "
        f"{baseline['pairwise_add_us']:.0f} us per [1024, 57, 57] float32 add"
    )
    for r in results:
        if r.n_envs == 1:
            print(f"  {r.map_name:<11} B=1 step = {r.step_us / small_op:,.0f} tiny-call equivalents")
    print(f"\ntotal {meta['total_s']:.1f}s, numpy {meta['numpy']}, python {meta['python']}, 1 thread")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
