"""``coma keys DIR``: make the CURVE key set for ``cluster.curve=true``.

The top-level parser (``coma_dist/cli.py``) calls :func:`add_keys_command` and hands
``args.command == "keys"`` to :func:`run_keys` (every ``coma`` command sits in the
``cli.py`` of the package whose code it runs). The file layout is described in
:mod:`coma_dist.wire.auth`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from coma_dist.wire.auth import (
    ALLOWED_DIR,
    CLIENTS_DIR,
    PUBLIC_SUFFIX,
    SECRET_SUFFIX,
    SERVER_NAME,
    AuthError,
    make_keys,
)

DEFAULT_CLIENT = "worker"


def add_keys_command(subparsers: argparse._SubParsersAction) -> None:
    """Register ``coma keys DIR [--clients NAME ...] [--force]``."""
    keys = subparsers.add_parser("keys", help="make CURVE keys and the worker allow-list for cluster.curve=true")
    keys.add_argument("dir", help="folder to write (server.key, server.key_secret, clients/, allowed/)")
    keys.add_argument(
        "--clients",
        nargs="+",
        default=[DEFAULT_CLIENT],
        metavar="NAME",
        help=f"one key pair per worker machine or group (default: {DEFAULT_CLIENT})",
    )
    keys.add_argument(
        "--force", action="store_true", help="replace an existing key set; every key issued before stops being accepted"
    )


def run_keys(args: argparse.Namespace) -> int:
    """Write the keys and say which files go where; 2 on a refusal or a bad name."""
    root = Path(args.dir).resolve()
    try:
        make_keys(root, args.clients, force=args.force)
    except (AuthError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for line in _report(root, args.clients):
        print(line)
    return 0


def _report(root: Path, clients: list[str]) -> list[str]:
    clients_dir, allowed_dir = root / CLIENTS_DIR, root / ALLOWED_DIR
    lines = [
        f"wrote CURVE keys to {root}",
        f"  learner:   {root / (SERVER_NAME + SECRET_SUFFIX)} (secret, stays on the learner machine)",
        f"  workers:   {root / (SERVER_NAME + PUBLIC_SUFFIX)} (server public key)",
        *(f"  client:    {clients_dir / (name + SECRET_SUFFIX)} (secret, for worker {name} only)" for name in clients),
        f"  allowed:   {allowed_dir}/ ({', '.join(n + PUBLIC_SUFFIX for n in clients)}; "
        "the learner accepts only these keys, read at start)",
        "",
        "on the learner and on workers of this machine:",
        f"  cluster.curve=true cluster.keys_dir={root}",
        "for a worker on another machine, copy into its own keys folder KEYS, keeping the layout:",
        f"  {root / (SERVER_NAME + PUBLIC_SUFFIX)} -> KEYS/{SERVER_NAME}{PUBLIC_SUFFIX}",
        f"  {clients_dir / ('NAME' + SECRET_SUFFIX)} -> KEYS/{CLIENTS_DIR}/NAME{SECRET_SUFFIX} "
        "(only that machine's own client)",
        "  then run it with cluster.curve=true cluster.keys_dir=KEYS",
    ]
    return lines
