"""A steady progress line for long runs: steps, speed, episodes, win rate, return, epsilon, ETA."""

from __future__ import annotations

import sys
import time
from collections import deque

from coma_dist.service.logs import emit


def format_duration(seconds: float) -> str:
    seconds = max(0, int(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m{secs:02d}s" if hours else f"{minutes}m{secs:02d}s"


class Progress:
    """Prints at most one line every ``interval_s`` seconds (and always on ``final``).

    The first line waits one interval and the rate is measured between updates, never from the start:
    after a resume the first batch comes from episodes queued in the checkpoint, played before it.
    """

    def __init__(
        self, t_max: int, interval_s: float, t_start: int = 0, stream=sys.stderr, clock=time.monotonic
    ) -> None:
        self.t_max, self.interval_s, self.stream, self.clock = t_max, interval_s, stream, clock
        self.started = clock()
        self.t_start = t_start
        self.last_print = self.started
        self.window: deque[tuple[float, int]] = deque(maxlen=20)

    def update(
        self,
        t_env: int,
        episodes: int,
        train_win: float,
        train_return: float,
        epsilon: float,
        test_win: float | None,
        final: bool = False,
        extra: str = "",
    ) -> str | None:
        now = self.clock()
        self.window.append((now, t_env))
        if not final and now - self.last_print < self.interval_s:
            return None
        self.last_print = now
        (t0, s0), (t1, s1) = self.window[0], self.window[-1]
        rate = (s1 - s0) / (t1 - t0) if t1 > t0 else (t_env - self.t_start) / max(now - self.started, 1e-9)
        eta = (self.t_max - t_env) / rate if rate > 0 else float("inf")
        test = f" | test win {test_win:.2f}" if test_win is not None else ""
        line = (
            f"[{100 * t_env / self.t_max:5.1f}%] t_env {t_env:,} | {rate:,.0f} steps/s | ep {episodes:,} | "
            f"win {train_win:.2f} | return {train_return:.2f} | eps {epsilon:.3f}{test} | "
            f"{extra + ' | ' if extra else ''}"
            f"ETA {format_duration(eta) if eta != float('inf') else '?'}"
        )
        emit("", line, stream=self.stream)
        return line
