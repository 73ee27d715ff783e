"""The progress line of a sweep (done/total, rate, ETA) on stderr."""

from __future__ import annotations

import math
import sys
import time


class _Progress:
    """A plain-text progress line on stderr: done/total, rate and ETA."""

    def __init__(self, total: int, enabled: bool, label: str = "sweep", stream=None):
        self.total = total
        self.done = 0
        self.enabled = enabled and total > 0
        self.stream = stream if stream is not None else sys.stderr
        self.label = label
        self.t0 = time.perf_counter()
        self._last = 0.0

    def _tty(self) -> bool:
        return bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, k: int) -> None:
        self.done += k
        if not self.enabled:
            return
        now = time.perf_counter()
        tty = self._tty()
        if now - self._last < (0.2 if tty else 5.0) and self.done < self.total:
            return
        self._last = now
        el = max(now - self.t0, 1e-9)
        rate = self.done / el
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        pct = 100.0 * self.done / self.total
        line = f"{self.label}: {self.done}/{self.total} runs ({pct:5.1f}%) {rate:8.1f} runs/s, ETA {eta:6.1f} s"
        # on a terminal the line is rewritten in place; in a log, one line every few seconds
        self.stream.write(f"\r{line} " if tty else f"{line}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            end = f"{self.label}: {self.done}/{self.total} runs in {time.perf_counter() - self.t0:.2f} s"
            self.stream.write(f"\r{end}{' ' * 30}\n" if self._tty() else f"{end}\n")
            self.stream.flush()
