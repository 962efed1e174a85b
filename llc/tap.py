"""The slot hook that hands each sensor frame from the tick to the link, without waiting."""

from __future__ import annotations

TAP_CAPACITY = 4  # sensor frames waiting for the link thread; older ones are stale anyway


class SensorTap:
    """The slot hook: hands each frame's counts to the link thread the moment they are in.

    Called by `TickLoop` in the tick at `slot` (the frame's last sampling slot). Real-time and
    allocation-free: the counts are copied into one of `capacity` preallocated lists (a slice
    assignment) and the producer's count goes up. One producer (the tick), one consumer (the
    link thread, `pop`), no lock: the tick never waits. A consumer `capacity` frames behind
    finds the oldest overwritten; those are counted in `dropped` (stale anyway).
    """

    def __init__(self, raw: list[int], slot: int, capacity: int = TAP_CAPACITY) -> None:
        self.raw = raw
        self.slot = slot
        self.capacity = capacity
        self._counts = [[0] * len(raw) for _ in range(capacity)]
        self._first_tick = [0] * capacity
        self.pushed = 0  # written by the tick only
        self._popped = 0  # written by the consumer only
        self._skipped = 0

    def __call__(self, tick: int) -> None:
        i = self.pushed % self.capacity
        self._counts[i][:] = self.raw
        self._first_tick[i] = tick - self.slot
        self.pushed += 1  # last: the slot is complete before the consumer can see it

    @property
    def pending(self) -> int:
        return min(self.pushed - self._popped, self.capacity)

    @property
    def dropped(self) -> int:
        return self._skipped + max(0, self.pushed - self.capacity - self._popped)

    def pop(self) -> tuple[int, tuple[int, ...]] | None:
        """The oldest frame not yet taken, as (first tick, counts), or None. Not real-time."""
        while True:
            pushed = self.pushed
            if self._popped >= pushed:
                return None
            if pushed - self._popped > self.capacity:  # overwritten while we were away
                self._skipped += pushed - self.capacity - self._popped
                self._popped = pushed - self.capacity
            i = self._popped % self.capacity
            item = self._first_tick[i], tuple(self._counts[i])
            if self.pushed - self._popped <= self.capacity:  # not overwritten during the copy
                self._popped += 1
                return item
