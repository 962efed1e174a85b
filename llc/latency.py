"""Tick lateness statistics that cost O(1) per tick and never allocate.

Lateness is how long after its absolute deadline a tick started. It is binned at 100 ns up
to `span_ns`; later ticks land in one overflow bin but still count toward `max_ns` and, past
one tick period, toward the overruns. `record` is the only real-time method: one division,
a list increment and two comparisons; everything that reads the bins runs after the loop.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

# the lateness histogram's edges wherever one is printed or logged (latency-test, /llc/status,
# the LLC's summary): the tick period (125 us) and the skip policy's bound are among them
LATE_EDGES_US = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 125.0, 200.0, 500.0, 1000.0, 2000.0)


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
        self.total_ns = 0

    def record(self, late_ns: int) -> None:
        """Count one tick that started `late_ns` after its deadline. Real-time."""
        self.count += 1
        if not late_ns:  # on time: bin 0; the total, max and overruns stay as they are
            self._bins[0] += 1
            return
        index = late_ns // 100
        self._bins[index if index < self._last else self._last] += 1
        self.total_ns += late_ns
        if late_ns > self.max_ns:
            self.max_ns = late_ns
        if late_ns > self.tick_ns:
            self.overruns += 1

    def reset(self) -> None:
        """Forget every tick counted so far (e.g. after a warm-up). Not real-time."""
        for index in range(len(self._bins)):
            self._bins[index] = 0
        self.count = self.max_ns = self.overruns = self.total_ns = 0

    def merge(self, other: LatencyHistogram) -> None:
        """Add another histogram's ticks (same bin width and span) to this one."""
        if len(other._bins) != len(self._bins):
            raise ValueError("histograms of different spans cannot be merged")
        for index, n in enumerate(other._bins):
            self._bins[index] += n
        self.count += other.count
        self.total_ns += other.total_ns
        self.overruns += other.overruns
        self.max_ns = max(self.max_ns, other.max_ns)

    @property
    def span_ns(self) -> int:
        """Lateness up to this is binned exactly; beyond it only `max_ns` is exact."""
        return self._last * self.BIN_NS

    def mean_ns(self) -> float:
        return self.total_ns / self.count if self.count else 0.0

    def percentile_ns(self, fraction: float, block: int = 256) -> int:
        """The smallest bin edge below which at least `fraction` of the ticks lie.

        Not real-time, but called beside a running tick (the LLC's status, every 100 ms), so it
        never holds the GIL for long: the ticks are `count` (not a sum of all 20,000 bins, one
        C call of ~0.1 ms that a waking tick would wait out: a late tick in every status period
        of the deployed LLC), and the bins are summed a block at a time at C speed (a few µs a
        call, the tick can take the GIL between them), then walked within one block. Read while
        the tick adds to the bins it is off by at most those ticks.
        """
        bins = self._bins
        count = self.count
        if count == 0:
            return 0
        target, seen, last = fraction * count, 0, self._last
        for start in range(0, len(bins), block):
            part = sum(bins[start:start + block])
            if seen + part < target:
                seen += part
                continue
            for index in range(start, min(start + block, len(bins))):
                seen += bins[index]
                if seen >= target:
                    return self.max_ns if index == last else min((index + 1) * self.BIN_NS, self.max_ns)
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

    def bucket_counts(self, edges_us: tuple[float, ...], block: int = 256) -> list[int]:
        """As `buckets_us`, but by slice sums at C speed, `block` bins a call (the whole span in
        about 0.1 ms, where the walk takes milliseconds, and never more than a few µs of the
        GIL at once): for the LLC's status log beside a running tick. Edges are rounded down
        to the bin width; the overflow bin counts in the last range."""
        bins = self._bins
        cuts = [0, *(min(round(e * 1000) // self.BIN_NS, self._last) for e in edges_us), len(bins)]
        return [sum(sum(bins[i:min(i + block, b)]) for i in range(a, b, block))
                for a, b in itertools.pairwise(cuts)]

    def buckets_us(self, edges_us: tuple[float, ...]) -> list[int]:
        """Tick counts in [0, e0), [e0, e1), ... [e_last, inf) for a printed histogram.

        Exact for edges that are multiples of the 0.1 µs bin width and lie within the span;
        the overflow bin counts toward the first range that starts at or below the span."""
        out = [0] * (len(edges_us) + 1)
        for index, n in enumerate(self._bins):
            if not n:
                continue
            low_us = index * self.BIN_NS / 1000.0
            slot = sum(1 for e in edges_us if low_us >= e)
            out[slot] += n
        return out
