"""Tick lateness statistics that cost O(1) per tick and never allocate.

Lateness is how long after its absolute deadline a tick started. It is binned at 100 ns up
to `span_ns`; later ticks land in one overflow bin but still count toward `max_ns` and, past
one tick period, toward the overruns.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LatencySummary:
    ticks: int
    late_p50_us: float
    late_p99_us: float
    late_p999_us: float
    late_max_us: float
    overruns: int


class LatencyHistogram:
    BIN_NS = 100

    def __init__(self, tick_ns: int, span_ns: int = 2_000_000) -> None:
        self.tick_ns = tick_ns
        self._bins = [0] * (span_ns // self.BIN_NS + 1)
        self._last = len(self._bins) - 1
        self.count = 0
        self.max_ns = 0
        self.overruns = 0

    def record(self, late_ns: int) -> None:
        """Real-time."""
        index = late_ns // 100
        self._bins[index if index < self._last else self._last] += 1
        self.count += 1
        if late_ns > self.max_ns:
            self.max_ns = late_ns
        if late_ns > self.tick_ns:
            self.overruns += 1

    def percentile_ns(self, fraction: float) -> int:
        """The smallest bin edge below which at least `fraction` of the ticks lie."""
        if self.count == 0:
            return 0
        target = fraction * self.count
        seen = 0
        for index, n in enumerate(self._bins):
            seen += n
            if seen >= target:
                return min((index + 1) * self.BIN_NS, self.max_ns) if index < self._last else self.max_ns
        return self.max_ns

    def summary(self) -> LatencySummary:
        us = 1e-3
        return LatencySummary(
            ticks=self.count,
            late_p50_us=self.percentile_ns(0.5) * us,
            late_p99_us=self.percentile_ns(0.99) * us,
            late_p999_us=self.percentile_ns(0.999) * us,
            late_max_us=self.max_ns * us,
            overruns=self.overruns,
        )

    def buckets_us(self, edges_us: tuple[float, ...]) -> list[int]:
        """Tick counts in [0, e0), [e0, e1), ... [e_last, inf) for a printed histogram."""
        out = [0] * (len(edges_us) + 1)
        for index, n in enumerate(self._bins):
            if not n:
                continue
            low_us = index * self.BIN_NS / 1000.0
            slot = sum(1 for e in edges_us if low_us >= e)
            out[slot] += n
        return out
