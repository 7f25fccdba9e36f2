"""The `coma` command: train, evaluate and report COMA / DE-COMA runs, and inspect the simulator.

Errors a user can fix (bad config, unknown map, missing file) print one clear
message on stderr and exit with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from coma_dist.registry import UnknownNameError


def _train(args: argparse.Namespace) -> int:
    from coma_dist.config import load_config
    from coma_dist.train.inline import train_inline

    cfg = load_config(args.config, args.overrides)
    if not args.inline:
        from learner.cluster import train_cluster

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


def _eval(args: argparse.Namespace) -> int:
    from coma_dist.train.evaluate_cli import run_eval

    result = run_eval(args.checkpoint, map_name=args.map, episodes=args.episodes, greedy=args.greedy,
                      render=args.render, seed=args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        print(" ".join(f"{k}={v}" for k, v in result.items()))
    return 0


def _health(args: argparse.Namespace) -> int:
    from coma_dist.service.http import probe

    ok, line = probe(args.host, args.port, ready=args.ready, timeout_s=args.timeout)
    if not args.quiet:
        print(line, file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


def build_parser() -> argparse.ArgumentParser:
    from coma_dist.config import RESUME_MODES

    parser = argparse.ArgumentParser(prog="coma", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train from a YAML config")
    train.add_argument("config", nargs="?", help="experiment YAML (layered over configs/default.yaml)")
    train.add_argument("overrides", nargs="*", help="key=value overrides, e.g. algo=central_v t_max=200000")
    train.add_argument("--inline", action="store_true",
                       help="simulator, actor and learner in one process (default: a local cluster, "
                            "coma-learner + `workers=N` coma-worker processes)")
    train.add_argument("--resume", nargs="?", const="always", choices=RESUME_MODES, metavar="auto",
                       help="continue from the run directory's latest checkpoint; `--resume auto`: when there is "
                            "one, else start fresh")
    train.add_argument("--force", action="store_true",
                       help="start fresh even if the run directory holds a run (the old one is archived beside it)")
    train.add_argument("--quiet", action="store_true", help="no progress lines")
    train.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    ev = sub.add_parser("eval", help="evaluate a checkpoint")
    ev.add_argument("checkpoint", help="a checkpoint file or a run directory (latest checkpoint)")
    ev.add_argument("--map", default=None, help="evaluate on another map with the same sizes")
    ev.add_argument("--episodes", type=int, default=32)
    ev.add_argument("--greedy", action="store_true", help="argmax actions (default: sampled, epsilon 0)")
    ev.add_argument("--render", default=None, metavar="FILE.gif", help="also write a replay of one battle")
    ev.add_argument("--seed", type=int, default=12345)
    ev.add_argument("--json", action="store_true")

    health = sub.add_parser("health", help="probe a daemon's /healthz (or /readyz): exit 0 when healthy")
    health.add_argument("--host", default="127.0.0.1")
    health.add_argument("--port", type=int, default=9100, help="the daemon's --metrics-port")
    health.add_argument("--ready", action="store_true", help="probe /readyz (ready to work) instead of /healthz")
    health.add_argument("--timeout", type=float, default=3.0, metavar="S")
    health.add_argument("--quiet", action="store_true")

    from coma_dist.keys_cli import add_keys_command
    from coma_dist.report_cli import add_report_command

    add_keys_command(sub)
    add_report_command(sub)
    try:
        from coma_dist.sim.cli import add_sim_commands
    except ImportError:  # the simulator CLI is optional at import time
        add_sim_commands = None
    if add_sim_commands is not None:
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
            return _train(args)
        if args.command == "eval":
            return _eval(args)
        if args.command == "health":
            return _health(args)
        if args.command == "keys":
            from coma_dist.keys_cli import run_keys

            return run_keys(args)
        if args.command == "report":
            from coma_dist.report_cli import run_report

            return run_report(args)
        from coma_dist.sim.cli import run_sim

        return run_sim(args)
    except (ConfigError, UnknownNameError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
