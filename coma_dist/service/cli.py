"""``coma health``: probe a daemon's ``/healthz`` (or ``/readyz``); exit 0 when healthy.

The top-level parser (``coma_dist/cli.py``) calls :func:`add_health_command` and hands
``args.command == "health"`` to :func:`run_health` (every ``coma`` command sits in the
``cli.py`` of the package whose code it runs).
"""

from __future__ import annotations

import argparse
import sys


def add_health_command(subparsers: argparse._SubParsersAction) -> None:
    """Register ``coma health [--host H] [--port P] [--ready] [--timeout S] [--quiet]``."""
    health = subparsers.add_parser("health", help="probe a daemon's /healthz (or /readyz): exit 0 when healthy")
    health.add_argument("--host", default="127.0.0.1")
    health.add_argument("--port", type=int, default=9100, help="the daemon's --metrics-port")
    health.add_argument("--ready", action="store_true", help="probe /readyz (ready to work) instead of /healthz")
    health.add_argument("--timeout", type=float, default=3.0, metavar="S")
    health.add_argument("--quiet", action="store_true")


def run_health(args: argparse.Namespace) -> int:
    from coma_dist.service.http import probe

    ok, line = probe(args.host, args.port, ready=args.ready, timeout_s=args.timeout)
    if not args.quiet:
        print(line, file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1
