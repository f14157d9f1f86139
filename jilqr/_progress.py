"""A dependency-free text progress bar for long runs."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """``bar.update(done, total)`` redraws one line on stderr; ``bar.close()`` ends it."""

    def __init__(self, label: str, width: int = 30, stream=None, enabled: bool = True):
        self.label = label
        self.width = width
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.start = time.perf_counter()
        self._last = ""

    def update(self, done: int, total: int, extra: str = ""):
        if not self.enabled:
            return
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        filled = int(round(frac * self.width))
        elapsed = time.perf_counter() - self.start
        line = f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {done}/{total} {elapsed:6.1f}s {extra}"
        self.stream.write(line.ljust(len(self._last)))
        self.stream.flush()
        self._last = line

    def close(self, message: str = ""):
        if self.enabled:
            self.stream.write((" " + message if message else "") + "\n")
            self.stream.flush()
