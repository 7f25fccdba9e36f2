"""The COMA paper's Table 1 on our simulator: heuristic, IAC-V, IAC-Q, central-V, central-QV and COMA.

    python bench/coma_table1.py [bw_3m bw_5m bw_5w bw_2d_3z] --seeds 3 --steps 1000000 [--cluster] [key=value ...]

The paper's StarCraft maps are our ``bw_*`` maps (Brood War rosters, a local field of view of
the unit's range, the paper's reward: ``reward_kind: coma`` in each map file). Per map the
heuristic (``focus_fire``: every agent shoots the enemy with the lowest health in range, the
paper's hand-coded baseline) plays ``--heuristic-episodes`` battles; every algorithm trains for
``--steps`` env steps per seed and its final policy plays the final 128-battle evaluation (the
paper's statistic: mean win % of the final policies). Then ``coma report --paper coma_table1``
prints our table beside the paper's (COMA 87 / 81 / 82 / 47).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import add_experiment_args, experiment_run, experiment_seeds, parse_experiment_args  # noqa: E402
from coma_dist.config import save_config  # noqa: E402
from coma_dist.loader import load_config  # noqa: E402
from coma_dist.report import write_report  # noqa: E402

MAPS = ("bw_3m", "bw_5m", "bw_5w", "bw_2d_3z")
ALGOS = ("iac_v", "iac_q", "central_v", "central_qv", "coma")
HEURISTIC_SEED = 2_000_003


def heuristic_run(map_name: str, seed: int, episodes: int, out: Path) -> Path:
    """Focus fire as a run directory the report reads like the trained ones (one evaluation point)."""
    from coma_dist.policies.scripted import make_policy
    from coma_dist.sim.bench import play_episodes
    from coma_dist.sim.engine import BatchedSim

    run_dir = out / f"{map_name}_heuristic_s{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    sim = BatchedSim(map_name, n_envs=min(episodes, 256), seed=HEURISTIC_SEED + seed)
    stats = play_episodes(sim, make_policy("focus_fire", sim, seed), episodes)
    cfg = load_config(None, [f"map={map_name}", f"seed={seed}", f"run_dir={run_dir}"])
    save_config(cfg, run_dir / "config.yaml")
    point = {
        "kind": "eval",
        "t_env": 0,
        "episodes": 0,
        "greedy_win_rate": stats["win_rate"],
        "greedy_return": stats["mean_return"],
        "greedy_length": stats["mean_length"],
    }
    lines = [point, {**point, "final": True, "greedy_episodes": episodes}]
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    summary = {
        "map": map_name,
        "algo": "heuristic",
        "policy": "focus_fire",
        "seed": seed,
        "env_steps": 0,
        "wall_s": 0.0,
        "final_win_rate": stats["win_rate"],
        "final_greedy_win_rate": stats["win_rate"],
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return run_dir


def trained_run(map_name: str, algo: str, seed: int, args: argparse.Namespace, overrides: list[str]) -> Path:
    settings = ["eval.interval=20000", "eval.final_episodes=128", "eval.sampled=false"]
    run_dir, summary, took = experiment_run(args, map_name, algo, seed, settings, overrides)
    print(
        f"coma_table1: {map_name} {algo} seed {seed}: final win {summary['final_win_rate']:.3f} ({took:.0f}s)",
        file=sys.stderr,
        flush=True,
    )
    return run_dir


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="*", default=list(MAPS))
    ap.add_argument("--heuristic-episodes", type=int, default=1000)
    ap.add_argument("--algos", default=",".join(ALGOS), help="comma-separated subset of " + ",".join(ALGOS))
    add_experiment_args(ap, "runs/coma_table1")
    args, maps, overrides = parse_experiment_args(ap)
    maps = maps or list(MAPS)
    out = Path(args.out)
    runs = []
    for map_name in maps:
        runs += [heuristic_run(map_name, seed, args.heuristic_episodes, out) for seed in experiment_seeds(args)]
        runs += [
            trained_run(map_name, algo, seed, args, overrides)
            for algo in args.algos.split(",")
            for seed in experiment_seeds(args)
        ]
    report = write_report(runs, out / "report", mode="greedy", paper="coma_table1")
    print(report.read_text())
    print(f"coma_table1: report in {report}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
