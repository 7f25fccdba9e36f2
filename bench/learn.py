"""Train inline and report throughput and the papers' statistics.

    python bench/learn.py 3m --algo coma --steps 1000000 --seeds 3 [--json] [key=value ...]

Evaluates every 5,000 env steps (as the DE-COMA paper does) and prints, per seed and
averaged: env steps/s (updates included), the final greedy test win rate, and the
DE-COMA statistic: mean, std, max and min of the test win rate over all evaluation
points of the run. Extra ``key=value`` arguments are config overrides.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from coma_dist.config import split_overrides  # noqa: E402
from coma_dist.loader import load_config  # noqa: E402
from coma_dist.train.inline import train_inline  # noqa: E402

KEYS = (
    "env_steps_per_s",
    "final_win_rate",
    "curve_mean_win_rate",
    "curve_std_win_rate",
    "curve_max_win_rate",
    "curve_min_win_rate",
    "mean_return",
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("map")
    parser.add_argument("--algo", default="coma")
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed+seeds-1")
    parser.add_argument("--eval-interval", type=int, default=5000)
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--run-root", default="runs/bench")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("overrides", nargs="*")
    args, extra = parser.parse_known_args()  # key=value overrides may follow the options
    overrides, unknown = split_overrides(extra)
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    args.overrides += overrides
    runs = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        overrides = [
            f"map={args.map}",
            f"algo={args.algo}",
            f"t_max={args.steps}",
            f"seed={seed}",
            f"eval.interval={args.eval_interval}",
            f"eval.episodes={args.eval_episodes}",
            "eval.sampled=false",
            f"run_dir={args.run_root}/{args.map}_{args.algo}_s{seed}_{int(time.time())}",
            "logging.checkpoint_interval=0",
            *args.overrides,
        ]
        cfg = load_config(None, overrides)
        summary = train_inline(cfg, quiet=args.json)
        runs.append(summary)
        if not args.json:
            print(
                f"seed {seed}: "
                + ", ".join(
                    f"{k}={summary[k]:.3f}" if isinstance(summary[k], float) else f"{k}={summary[k]}" for k in KEYS
                ),
                flush=True,
            )
    result = {k: _mean([r[k] for r in runs]) for k in KEYS}
    result.update(
        {
            "map": args.map,
            "algo": args.algo,
            "steps": args.steps,
            "seeds": args.seeds,
            "per_seed": [{k: r[k] for k in (*KEYS, "run_dir")} for r in runs],
        }
    )
    if args.json:
        print(json.dumps(result))
    else:
        print(" | ".join(f"{k} {result[k]:.3f}" for k in KEYS if result[k] is not None))
    return 0


def _mean(values: list) -> float | None:
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


if __name__ == "__main__":
    sys.exit(main())
