"""COMA and DE-COMA side by side at the same budget, then `coma report` with the DE-COMA paper's figures.

    python bench/de_vs_coma.py 3m 8m 2s3z --seeds 3 --steps 1000000 [--algos coma,de_coma] [--cluster]
                               [--workers N] [key=value ...]

Runs (map x seed x algorithm) one after another (never two at once: they would share the
cores), each in ``--out/<map>_<algo>_s<seed>``, evaluating every 5,000 env steps (32 greedy
battles, the DE-COMA paper's schedule) and a final 128-battle test. DE-COMA's fitness battles
count toward its budget (``de.count_in_budget=true``), so both algorithms spend the same number
of env steps in total; pass ``de.count_in_budget=false`` to give DE-COMA its fitness steps on
top. Then writes ``--out/report/report.md`` (Table 3 and Table 8 statistics, Friedman ranks,
learning curves with a band over seeds) and prints its main table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import add_experiment_args, experiment_run, experiment_seeds, parse_experiment_args  # noqa: E402
from coma_dist.report import write_report  # noqa: E402

ALGOS = ("coma", "de_coma")


def run_one(map_name: str, algo: str, seed: int, args: argparse.Namespace, overrides: list[str]) -> Path:
    settings = [
        "eval.interval=5000",
        "eval.episodes=32",
        "eval.final_episodes=128",
        "eval.sampled=false",
        "de.count_in_budget=true",
    ]
    config = f"configs/{map_name}.yaml" if Path(f"configs/{map_name}.yaml").exists() else None
    run_dir, summary, took = experiment_run(args, map_name, algo, seed, settings, overrides, config)
    print(
        f"de_vs_coma: {map_name} {algo} seed {seed}: curve mean {summary['curve_mean_win_rate']:.3f}, final "
        f"{summary['final_win_rate']:.3f}, {summary['env_steps']:,} training + {summary.get('de_env_steps', 0):,} "
        f"fitness env steps in {took:.0f}s",
        file=sys.stderr,
        flush=True,
    )
    return run_dir


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="+", help="map names, e.g. 3m 8m 2s3z 2s_vs_1sc")
    ap.add_argument("--algos", default=",".join(ALGOS), help="a subset, e.g. de_coma when COMA's runs exist")
    add_experiment_args(ap, "runs/de_vs_coma")
    args, maps, overrides = parse_experiment_args(ap)
    algos = args.algos.split(",")
    if not set(algos) <= set(ALGOS):
        ap.error(f"--algos: valid ones are {', '.join(ALGOS)}, got {args.algos!r}")
    runs = [run_one(m, algo, seed, args, overrides) for m in maps for seed in experiment_seeds(args) for algo in algos]
    report = write_report(runs, Path(args.out) / "report", mode="greedy", paper="de_coma")
    print(report.read_text())
    print(f"de_vs_coma: report in {report}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
