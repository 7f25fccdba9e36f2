"""Rate-limited log lines: a flood of bad messages must not become a flood of output."""

from __future__ import annotations

import sys
import time

from coma_dist.service.logs import emit


class RateLimitedLog:
    """At most one line per ``key`` every ``interval_s``; the next line says how many were folded."""

    def __init__(self, prefix: str, interval_s: float = 10.0, stream=sys.stderr, clock=time.monotonic) -> None:
        self.prefix, self.interval_s, self.stream, self.clock = prefix, interval_s, stream, clock
        self.last: dict[str, float] = {}
        self.folded: dict[str, int] = {}

    def __call__(self, key: str, text: str) -> bool:
        now = self.clock()
        if now - self.last.get(key, -1e18) < self.interval_s:
            self.folded[key] = self.folded.get(key, 0) + 1
            return False
        more = self.folded.pop(key, 0)
        suffix = f" (+{more} more like it since the last line)" if more else ""
        emit(self.prefix, f"{text}{suffix}", "warning", self.stream)
        self.last[key] = now
        return True
