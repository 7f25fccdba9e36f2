"""The DE-COMA paper's comparison by one command: its algorithms at the same budget, then `coma report`.

    python bench/de_vs_coma.py 2s_vs_1sc 2s3z 3m 8m --seeds 3 --steps 1000000
                               [--algos de_coma,coma,qmix,vdn,qtran_base] [--cluster] [--workers N] [key=value ...]

Runs (map x seed x algorithm) one after another (never two at once: they would share the
cores), each in ``--out/<map>_<algo>_s<seed>``, evaluating every 5,000 env steps (32 greedy
battles, the DE-COMA paper's schedule) and a final 128-battle test. The default ``--algos`` is
every column of the paper's Table 3 this project implements; ``de_<algo>`` runs DE over another
algorithm's agent network (``de.enabled=true``). DE's fitness battles count toward its budget
(``de.count_in_budget=true``), so every algorithm spends the same number of env steps in total;
pass ``de.count_in_budget=false`` to give DE its fitness steps on top (``de.*`` overrides reach the
DE runs only). Then writes ``--out/report/report.md`` (Tables 3 and 8: mean, std, max and min of the
greedy test win rate and return over the curve, each beside the paper's; Friedman ranks beside
Tables 4-7; learning curves with a band over seeds) and prints it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import add_experiment_args, experiment_run, experiment_seeds, parse_experiment_args  # noqa: E402
from coma_dist.config import ALGOS as IMPLEMENTED  # noqa: E402
from coma_dist.config import VALUE_ALGOS  # noqa: E402
from coma_dist.report import PAPER_ALGOS, write_report  # noqa: E402

ALGOS = tuple(a for a in PAPER_ALGOS if a in IMPLEMENTED)  # the paper's columns this project has
MISSING = tuple(a for a in PAPER_ALGOS if a not in IMPLEMENTED)


def algo_and_de(name: str) -> tuple[str, bool]:
    """``de_qmix`` -> ('qmix', True); ``de_coma`` is its own algorithm (DE always on)."""
    if name.startswith("de_") and name != "de_coma":
        return name[3:], True
    return name, name == "de_coma"


def run_overrides(algo: str, de: bool, overrides: list[str]) -> list[str]:
    """The user's overrides for one run: de.* only where DE runs, value.* only for a value-based learner
    (elsewhere the config refuses them, rightly: they would do nothing there)."""
    value = algo in VALUE_ALGOS
    return [o for o in overrides if (de or not o.startswith("de.")) and (value or not o.startswith("value."))]


def run_one(name: str, map_name: str, seed: int, args: argparse.Namespace, overrides: list[str]) -> Path:
    algo, de = algo_and_de(name)
    settings = ["eval.interval=5000", "eval.episodes=32", "eval.final_episodes=128", "eval.sampled=false"]
    if de:  # its fitness battles count toward the budget: every algorithm spends the same env steps in total
        settings += [*(["de.enabled=true"] if algo != "de_coma" else []), "de.count_in_budget=true"]
    mine = run_overrides(algo, de, overrides)
    config = f"configs/{map_name}.yaml" if Path(f"configs/{map_name}.yaml").exists() else None
    run_dir, summary, took = experiment_run(args, map_name, algo, seed, settings, mine, config, label=name)
    print(
        f"de_vs_coma: {map_name} {name} seed {seed}: curve mean {summary['curve_mean_win_rate']:.3f}, final "
        f"{summary['final_win_rate']:.3f}, {summary['env_steps']:,} training + {summary.get('de_env_steps', 0):,} "
        f"fitness env steps in {took:.0f}s",
        file=sys.stderr,
        flush=True,
    )
    return run_dir


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="+", help="map names, e.g. 3m 8m 2s3z 2s_vs_1sc")
    ap.add_argument("--algos", default=",".join(ALGOS), help="e.g. de_coma,coma,qmix; de_<algo>: DE over <algo>")
    add_experiment_args(ap, "runs/de_vs_coma")
    args, maps, overrides = parse_experiment_args(ap)
    algos = args.algos.split(",")
    unknown = [a for a in algos if algo_and_de(a)[0] not in IMPLEMENTED]
    if unknown:
        ap.error(f"--algos: {', '.join(unknown)} not implemented here; valid: {', '.join(IMPLEMENTED)} (de_<algo> too)")
    if MISSING:
        print(f"de_vs_coma: not implemented here yet, paper's figures only: {', '.join(MISSING)}", file=sys.stderr)
    seeds = experiment_seeds(args)
    runs = [run_one(a, m, seed, args, overrides) for m in maps for seed in seeds for a in algos]
    report = write_report(runs, Path(args.out) / "report", mode="greedy", paper="de_coma")
    print(report.read_text())
    print(f"de_vs_coma: report in {report}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
