"""A dependency-free progress bar on stderr (a line per 10 % when not a terminal)."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    def __init__(self, total: float, width: int = 30, quiet: bool = False, unit: str = "") -> None:
        """``unit``: "" shows simulated time (t=value/total s), otherwise a count of it."""
        self.total = max(total, 1e-9)
        self.width = width
        self.quiet = quiet
        self.unit = unit
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.last_decile = -1
        self.shown = False

    def update(self, value: float, note: str = "") -> None:
        if self.quiet:
            return
        frac = min(max(value / self.total, 0.0), 1.0)
        done = f"{value:.0f}/{self.total:.0f} {self.unit}" if self.unit else f"t={value:6.1f}/{self.total:.0f} s"
        line = (f"[{'#' * int(frac * self.width):<{self.width}}] {frac * 100:5.1f}%  {done}  "
                f"{time.monotonic() - self.t0:5.0f} s wall  {note}")
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
            self.shown = True
        elif int(frac * 10) > self.last_decile:
            self.last_decile = int(frac * 10)
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.shown:
            print(file=sys.stderr, flush=True)
