"""The `coma` command: train, evaluate and report COMA / DE-COMA runs, and inspect the simulator.

One naming rule for the commands: each sits in the ``cli.py`` of the package whose code
it runs, as ``add_<name>_command(subparsers)`` and ``run_<name>(args)`` (``coma eval``:
``train/cli.py``; ``coma keys``: ``wire/cli.py``; ``coma health``: ``service/cli.py``;
``coma sim ...``: ``sim/cli.py``; the daemons: ``learner/cli.py``, ``workers/cli.py``).
This module builds the root parser and holds the commands of the package's top level:
``train`` (inline, or the local cluster of ``service/local_cluster.py``) and ``report``
(``report.py``).

Errors a user can fix (bad config, unknown map, missing file) print one clear
message on stderr and exit with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from coma_dist.registry import UnknownNameError

REPORT_OUT = "runs/report"  # beside the runs (git-ignored), not in whatever folder the command ran from


def run_train(args: argparse.Namespace) -> int:
    """``coma train``: inline (``--inline``) or as a local cluster of daemon processes; prints the summary."""
    from coma_dist.loader import load_config
    from coma_dist.train.inline import train_inline

    cfg = load_config(args.config, args.overrides)
    if not args.inline:
        from coma_dist.service.local_cluster import train_cluster

        rc, summary = train_cluster(cfg, resume=args.resume, quiet=args.quiet, force=args.force)
        if summary is None:
            print("coma: the learner wrote no summary", file=sys.stderr)
            return rc or 1
        _print_summary(summary, args.json)
        return rc
    summary = train_inline(cfg, resume=args.resume, quiet=args.quiet, force=args.force)
    _print_summary(summary, args.json)
    return 1 if summary.get("error") else 0


def _print_summary(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary))
    else:
        from coma_dist.train.summary import summary_line

        print(summary_line(summary))


def add_report_command(subparsers: argparse._SubParsersAction) -> None:
    """Register ``coma report RUN_DIR ... [--out DIR] [--mode greedy|sampled] [--paper ...]``."""
    from coma_dist.report import MODES, PAPERS

    rep = subparsers.add_parser("report", help="tables (DE-COMA Tables 3/8 statistics, ranks) and curves of runs")
    rep.add_argument(
        "runs",
        nargs="+",
        metavar="RUN_DIR",
        help="run directories (a folder of run directories stands for all of them)",
    )
    rep.add_argument(
        "--out", default=REPORT_OUT, help=f"folder for report.md, report.json and PNGs (default: {REPORT_OUT})"
    )
    rep.add_argument("--mode", choices=MODES, default="greedy", help="which evaluation curve to compare")
    rep.add_argument(
        "--paper",
        choices=PAPERS,
        default="none",
        help="put published figures beside ours: de_coma (Tables 3/8) or coma_table1 (final win %%)",
    )


def run_report(args: argparse.Namespace) -> int:
    """``coma report``: write the report, print its path and the win-rate table; 2 on a run directory we cannot
    read (the statistics are described in :mod:`coma_dist.report`)."""
    from coma_dist.report import ReportError, expand_run_dirs, load_run, win_table, write_report

    try:
        runs = [load_run(p, args.mode) for p in expand_run_dirs(args.runs)]
        path = write_report(runs, args.out, args.mode, args.paper)
    except (ReportError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report = json.loads((path.parent / "report.json").read_text())
    print(f"wrote {path}")
    for line in win_table(report):
        print(line)
    for verdict in report["verdicts"]:
        print(verdict["text"])
    return 0


def add_train_command(subparsers: argparse._SubParsersAction) -> None:
    """Register ``coma train [CONFIG] [key=value ...] [--inline] [--resume [auto]] [--force] [--quiet] [--json]``."""
    from coma_dist.config import RESUME_MODES

    train = subparsers.add_parser("train", help="train from a YAML config")
    train.add_argument("config", nargs="?", help="experiment YAML (layered over configs/default.yaml)")
    train.add_argument("overrides", nargs="*", help="key=value overrides, e.g. algo=central_v t_max=200000")
    train.add_argument(
        "--inline",
        action="store_true",
        help="simulator, actor and learner in one process (default: a local cluster, "
        "coma-learner + `workers=N` coma-worker processes)",
    )
    train.add_argument(
        "--resume",
        nargs="?",
        const="always",
        choices=RESUME_MODES,
        metavar="auto",
        help="continue from the run directory's latest checkpoint; `--resume auto`: when there is "
        "one, else start fresh",
    )
    train.add_argument(
        "--force",
        action="store_true",
        help="start fresh even if the run directory holds a run (the old one is archived beside it)",
    )
    train.add_argument("--quiet", action="store_true", help="no progress lines")
    train.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="coma", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    from coma_dist.service.cli import add_health_command
    from coma_dist.sim.cli import add_sim_commands
    from coma_dist.train.cli import add_eval_command
    from coma_dist.wire.cli import add_keys_command

    add_train_command(sub)
    add_eval_command(sub)
    add_health_command(sub)
    add_keys_command(sub)
    add_report_command(sub)
    add_sim_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from coma_dist.config import resume_argv

    parser = build_parser()
    args, extra = parser.parse_known_args(resume_argv(sys.argv[1:] if argv is None else list(argv)))
    # key=value overrides may come after options (`train cfg.yaml --inline algo=central_v`)
    if args.command == "train":
        from coma_dist.config import split_overrides

        more, extra = split_overrides(extra)
        args.overrides = [*args.overrides, *more]
        if args.config and "=" in args.config and not Path(args.config).is_file():  # no file, only overrides
            args.overrides, args.config = [args.config, *args.overrides], None
    if extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    from coma_dist.config import ConfigError

    try:
        if args.command == "train":
            return run_train(args)
        if args.command == "eval":
            from coma_dist.train.cli import run_eval

            return run_eval(args)
        if args.command == "health":
            from coma_dist.service.cli import run_health

            return run_health(args)
        if args.command == "keys":
            from coma_dist.wire.cli import run_keys

            return run_keys(args)
        if args.command == "report":
            return run_report(args)
        from coma_dist.sim.cli import run_sim

        return run_sim(args)
    except (ConfigError, UnknownNameError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
