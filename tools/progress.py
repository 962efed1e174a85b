"""A one-line progress bar on stderr for long-running commands (no dependency).

Drawn only when the stream is a terminal, so logs and pipes never get carriage returns, and
redrawn at most every `min_interval_s` so a fast loop does not spend its time printing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


def render(label: str, done: int, total: int | None, rate: float | None, unit: str = "periods",
           width: int = 24) -> str:
    """The bar's text: label, bar and percent (when the total is known), count, rate."""
    parts = [label]
    if total:
        frac = min(1.0, max(0.0, done / total))
        filled = round(frac * width)
        parts.append(f"[{'#' * filled}{'.' * (width - filled)}] {100 * frac:5.1f}%")
        parts.append(f"{done}/{total} {unit}")
    else:
        parts.append(f"{done} {unit}")
    if rate is not None:
        parts.append(f"{rate:,.0f} {unit}/s")
    return "  ".join(parts)


class ProgressBar:
    def __init__(self, label: str, stream: TextIO | None = None, *, unit: str = "periods",
                 enabled: bool | None = None, min_interval_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.unit = unit
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(isatty and isatty()) if enabled is None else enabled
        self.min_interval_s = min_interval_s
        self.clock = clock
        self._start = clock()
        self._last_draw: float | None = None
        self._drawn = 0  # characters of the last line, to blank a shorter one

    def __call__(self, done: int, total: int | None) -> None:
        self.update(done, total)

    def update(self, done: int, total: int | None) -> None:
        if not self.enabled:
            return
        now = self.clock()
        final = total is not None and done >= total
        if not final and self._last_draw is not None and now - self._last_draw < self.min_interval_s:
            return
        self._last_draw = now
        elapsed = now - self._start
        text = render(self.label, done, total, done / elapsed if elapsed > 0 else None, self.unit)
        pad = " " * max(0, self._drawn - len(text))
        self.stream.write(f"\r{text}{pad}")
        self.stream.flush()
        self._drawn = len(text)

    def close(self) -> None:
        """End the line (the next output starts on a fresh one)."""
        if self.enabled and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = 0
