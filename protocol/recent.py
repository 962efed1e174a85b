"""The newest N integer samples of a link figure, in memory that is all there from the start.

A `deque(maxlen=N)` of Python ints grows by a block and an int object per sample until it is
full (27 minutes of 80 Hz frames for the HLC's arrival offsets): a real-time daemon's memory
then climbs for the first half hour of every run, and a soak cannot tell that from a leak. The
ring here is one int64 array, allocated and written through when the daemon starts; appending
is an index store. Order is not kept: the figures drawn from it (percentiles, min, max) do not
need it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


class RecentValues:
    """The newest `capacity` values appended (int64)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"RecentValues: capacity must be >= 1, got {capacity}")
        self._ring = np.full(capacity, 0, dtype=np.int64)  # full, not empty: its pages touched now
        self._appended = 0

    def append(self, value: int) -> None:
        self._ring[self._appended % len(self._ring)] = value
        self._appended += 1

    def __len__(self) -> int:
        return min(self._appended, len(self._ring))

    def values(self) -> npt.NDArray[np.int64]:
        """The samples held, in no particular order (a copy)."""
        return self._ring[: len(self)].copy()

    def percentile(self, q: float) -> int | None:
        """The sample at rank `int(q * n)` of the sorted samples (clamped), or None if empty."""
        n = len(self)
        if n == 0:
            return None
        ordered = np.sort(self._ring[:n])
        return int(ordered[min(n - 1, int(q * n))])

    def max(self) -> int | None:
        return int(self._ring[: len(self)].max()) if len(self) else None

    def min(self) -> int | None:
        return int(self._ring[: len(self)].min()) if len(self) else None
