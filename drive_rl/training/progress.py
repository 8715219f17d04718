"""A plain one-line progress display on stderr: decisions/s, recent return and collision rate.

No dependency: on a terminal the line is redrawn in place (``\\r``); elsewhere (a log file, CI)
a full line is printed every ``log_interval_s`` seconds instead.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import TextIO


class Progress:
    def __init__(
        self,
        total: int,
        *,
        start: int = 0,
        enabled: bool = True,
        stream: TextIO | None = None,
        window: int = 20,
        log_interval_s: float = 10.0,
    ) -> None:
        self.total = total
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.returns: deque[float] = deque(maxlen=window)
        self.collisions: deque[float] = deque(maxlen=window)
        self.last_eval: str = ""
        self._t0 = time.perf_counter()
        self._start = start
        self._last_draw = 0.0
        self._interval_s = 0.2 if self.tty else log_interval_s
        self._width = 0

    def episode(self, summary: dict[str, float]) -> None:
        self.returns.append(summary["return"])
        self.collisions.append(summary["collision"])

    def evaluation(self, step: int, mean_return: float, collision: float) -> None:
        self.last_eval = f" | eval@{step}: return {mean_return:.2f}, collision {collision:.0%}"

    def update(self, decisions: int, *, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last_draw < self._interval_s:
            return
        self._last_draw = now
        elapsed = max(now - self._t0, 1e-9)
        rate = (decisions - self._start) / elapsed
        fraction = min(1.0, decisions / self.total) if self.total else 1.0
        bar = "#" * int(20 * fraction)
        recent = ""
        if self.returns:
            recent = (
                f" | return {sum(self.returns) / len(self.returns):.2f}"
                f" collision {sum(self.collisions) / len(self.collisions):.0%}"
                f" (last {len(self.returns)})"
            )
        line = (
            f"[{bar:<20}] {decisions}/{self.total} decisions {rate:.0f}/s{recent}{self.last_eval}"
        )
        if self.tty:
            pad = max(0, self._width - len(line))
            self.stream.write("\r" + line + " " * pad)
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self, decisions: int) -> None:
        if not self.enabled:
            return
        self.update(decisions, force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
