"""The daemons' log lines: plain, with a timestamp and a level, or one JSON object per line.

``coma-learner`` and ``coma-worker`` take ``--log-format`` (default ``text``: an ISO-8601 UTC
timestamp and the level before each line, what an operator reading ``docker logs`` or a file
needs); ``json`` writes ``{"ts", "level", "source", "msg"}`` per line for a log shipper;
``plain`` is the line alone, what ``coma train`` prints on a laptop (its local cluster starts
the daemons so, and the inline trainer never changes it). ``COMA_LOG_FORMAT`` sets the default.
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import TextIO

LOG_FORMATS = ("plain", "text", "json")
_format = os.environ.get("COMA_LOG_FORMAT", "plain")


def set_log_format(fmt: str) -> None:
    """This process's format from now on (a daemon's ``--log-format``); children inherit it."""
    global _format
    if fmt not in LOG_FORMATS:
        raise ValueError(f"log format must be one of {', '.join(LOG_FORMATS)}, got {fmt!r}")
    _format = fmt
    os.environ["COMA_LOG_FORMAT"] = fmt


def format_line(source: str, text: str, level: str = "info", fmt: str | None = None, now: float | None = None) -> str:
    """One log line of ``text`` from ``source`` (e.g. ``coma-learner``; empty: none) in ``fmt``."""
    fmt = fmt or _format
    plain = f"{source}: {text}" if source else text
    if fmt == "plain":
        return plain
    stamp = time.time() if now is None else now
    ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(stamp)) + f".{int(stamp % 1 * 1000):03d}Z"
    if fmt == "json":
        return json.dumps({"ts": ts, "level": level, "source": source, "msg": text})
    return f"{ts} {level.upper():<7} {plain}"


def emit(source: str, text: str, level: str = "info", stream: TextIO | None = None) -> None:
    """Write one line (stdout by default) and flush it: daemons' output goes to pipes and log collectors."""
    print(format_line(source, text, level), file=sys.stdout if stream is None else stream, flush=True)


def add_log_format_flag(parser) -> None:  # noqa: ANN001 (an argparse parser)
    """The daemons' ``--log-format``; without it, ``COMA_LOG_FORMAT``, else ``text``."""
    parser.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default=os.environ.get("COMA_LOG_FORMAT", "text"),
        help="log lines: text (timestamp and level, the default), json (one object per line) or plain",
    )
