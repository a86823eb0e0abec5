"""A minimal progress bar for the command line tools (stderr, one updating line)."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    def __init__(self, total: int, label: str = "", stream=None, width: int = 28) -> None:
        self.total = max(1, total)
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.start = time.monotonic()
        self.n = 0

    def update(self, n: int = 1, info: str = "") -> None:
        self.n = min(self.total, self.n + n)
        frac = self.n / self.total
        elapsed = time.monotonic() - self.start
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        bar = "#" * int(frac * self.width)
        self.stream.write(f"\r{self.label} [{bar:<{self.width}}] {self.n}/{self.total} "
                          f"{elapsed:5.0f}s eta {eta:4.0f}s {info}   ")
        self.stream.flush()

    def show(self, fraction: float, info: str = "") -> None:
        """Draw the bar at ``fraction`` (0..1) of the total, for work measured as a fraction."""
        self.update(int(round(fraction * self.total)) - self.n, info)

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()
