"""Helpers the benchmark scripts share: local-cluster overrides, the options of the many-run experiments, and
training one run to its summary (reusing a finished one).

Imported as ``bench.common`` by scripts run from a checkout (``.venv/bin/python bench/x.py``), which put the
repository root on ``sys.path`` first.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from coma_dist.config import Config, config_to_dict
from coma_dist.loader import load_config
from coma_dist.service.local_cluster import ClusterError, train_cluster
from coma_dist.train.run_dir import default_run_dir, finished_summary


def train_summary(cfg: Config, cluster: bool, quiet: bool = True, force: bool = False) -> dict:
    """Train ``cfg`` inline or as a local cluster and return the summary (benchmarks run many such runs).

    A finished run of the same config in the run directory is reused (unless ``force``, which
    archives it and trains again), so an interrupted benchmark picks up where it stopped.
    """
    if not force:
        done = finished_summary(default_run_dir(cfg), config_to_dict(cfg))
        if done is not None:
            if not quiet:
                print(f"coma: {default_run_dir(cfg)} already holds this finished run; reusing it", flush=True)
            return done
    if not cluster:
        from coma_dist.train.inline import train_inline

        return train_inline(cfg, quiet=quiet, force=force)
    rc, summary = train_cluster(cfg, quiet=quiet, force=force)
    if rc != 0 or summary is None:
        raise ClusterError(f"{default_run_dir(cfg)}: the local cluster failed (status {rc})")
    return summary


def experiment_run(
    args: argparse.Namespace,
    map_name: str,
    algo: str,
    seed: int,
    settings: list[str],
    overrides: list[str],
    config: str | None = None,
    label: str | None = None,
) -> tuple[Path, dict, float]:
    """One (map, algo, seed) run of an experiment benchmark under ``--out``: inline or a local cluster (``--cluster``,
    ``--workers``), ``--steps`` long, the bench's ``settings`` under the user's ``overrides``; a finished run of
    the same config is reused; ``label`` names the run in place of ``algo`` (de_qmix: algo qmix with DE on).
    Returns (run directory, summary, seconds taken)."""
    run_dir = Path(args.out) / f"{map_name}_{label or algo}_s{seed}"
    cluster = cluster_overrides(args.workers) if args.cluster else []
    cfg = load_config(
        config,
        [
            f"map={map_name}",
            f"algo={algo}",
            f"seed={seed}",
            f"t_max={args.steps}",
            *settings,
            f"run_dir={run_dir}",
            *cluster,
            *overrides,
        ],
    )
    started = time.monotonic()
    summary = train_summary(cfg, cluster=args.cluster, force=args.force)
    return run_dir, summary, time.monotonic() - started


def cluster_overrides(workers: int) -> list[str]:
    """A local cluster of ``workers`` with its metrics servers off (benchmarks and tests)."""
    return [f"workers={workers}", "cluster.metrics_port=0", "cluster.worker_metrics_port=0"]


def add_experiment_args(ap: argparse.ArgumentParser, out: str) -> None:
    """The options every many-run experiment benchmark shares (bench/de_vs_coma.py, bench/coma_table1.py)."""
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="seeds first-seed .. first-seed + seeds - 1 (split one experiment over processes)",
    )
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--out", default=out)
    ap.add_argument(
        "--force",
        action="store_true",
        help="train every run again (old run directories are archived; default: reuse finished ones)",
    )
    ap.add_argument("--cluster", action="store_true", help="train each run as a local cluster (default: inline)")
    ap.add_argument("--workers", type=int, default=1)


def experiment_seeds(args: argparse.Namespace) -> range:
    """The seeds an experiment benchmark runs (``--first-seed``, ``--seeds``)."""
    return range(args.first_seed, args.first_seed + args.seeds)


def parse_experiment_args(ap: argparse.ArgumentParser) -> tuple[argparse.Namespace, list[str], list[str]]:
    """(args, maps, key=value overrides); overrides may sit among the map names or after the options."""
    from coma_dist.config import split_overrides

    args, extra = ap.parse_known_args()
    overrides, unknown = split_overrides(extra)
    if unknown:
        ap.error(f"unrecognized arguments: {' '.join(unknown)}")
    maps = [m for m in args.maps if "=" not in m]
    return args, maps, overrides + [m for m in args.maps if "=" in m]
