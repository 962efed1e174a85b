"""The real-time clock: absolute tick deadlines on the monotonic clock, sleep then spin.

Tick k's deadline is t0 + k * 1e9 / tick_hz ns on `time.perf_counter_ns` (CLOCK_MONOTONIC),
t0 being the time of `start()`. Deadlines are absolute, so lateness never accumulates: a
late tick starts at once and the next deadline is where it always was. No tick is ever
skipped; catching up after an overrun simply means several ticks start back to back.

`wait(tick)` is the real-time part. It sleeps until `spin_s` before the deadline (the
kernel's wake-up is late by up to its timer slack plus the scheduling latency, tens of µs
when nothing is tuned), then busy-waits on the clock to the deadline itself. The spin makes
the start precise; the sleep keeps the loop off the CPU for most of each tick, which is what
lets a SCHED_FIFO loop avoid the kernel's RT throttling (see `llc.rtsetup`).

The time source, the sleep function and the wall clock are constructor arguments so that
tests drive the clock with a fake time and never depend on the machine's speed.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from llc.clock import Clock

TimeSource = Callable[[], int]
Sleep = Callable[[float], None]


class RealTimeClock(Clock):
    """Absolute deadlines t0 + tick * tick period; `wait` returns the lateness in ns.

    `late_ticks` counts the ticks whose deadline had already passed when `wait` was called
    (they returned without sleeping); `overruns` those that were more than a whole tick
    period late, the same definition as `LatencyHistogram.overruns`.
    """

    def __init__(
        self,
        tick_hz: int,
        spin_s: float = 40e-6,
        time_ns: TimeSource = time.perf_counter_ns,
        sleep: Sleep = time.sleep,
        wall_ns: TimeSource = time.time_ns,
    ) -> None:
        super().__init__(tick_hz)
        if spin_s < 0:
            raise ValueError("spin_s must be >= 0")
        self.spin_ns = round(spin_s * 1e9)
        self._time_ns = time_ns
        self._sleep = sleep
        self._wall_ns = wall_ns
        self.t0_ns = time_ns()
        self._epoch_offset_ns = wall_ns() - self.t0_ns
        self.late_ticks = 0
        self.overruns = 0

    def start(self) -> None:
        """Tick 0's deadline is now; later deadlines follow on the absolute schedule.

        Not real-time. Also takes the wall-clock offset that `now_ns` adds to the monotonic
        clock, so timestamps and deadlines come from one time base.
        """
        now = self._time_ns()
        self._epoch_offset_ns = self._wall_ns() - now
        self.t0_ns = now
        self.late_ticks = 0
        self.overruns = 0

    @property
    def t0_wall_ns(self) -> int:
        """Tick 0 in wall-clock ns since the Unix epoch: the log time of tick 0."""
        return self.t0_ns + self._epoch_offset_ns

    def deadline_ns(self, tick: int) -> int:
        """Tick `tick`'s deadline on the monotonic clock (exact for any tick_hz)."""
        return self.t0_ns + tick * 1_000_000_000 // self.tick_hz

    def wait(self, tick: int) -> int:
        """Sleep, then spin, until tick `tick`'s deadline; return its lateness in ns (>= 0).

        Real-time: integer arithmetic, one sleep at most, no allocation beyond ints.
        """
        clock = self._time_ns
        deadline = self.t0_ns + tick * 1_000_000_000 // self.tick_hz
        now = clock()
        if now < deadline:
            asleep = deadline - now - self.spin_ns
            if asleep > 0:
                self._sleep(asleep * 1e-9)
                now = clock()
            while now < deadline:
                now = clock()
        else:
            self.late_ticks += 1
        late = now - deadline
        if late > self.tick_ns:
            self.overruns += 1
        return late

    def now_ns(self) -> int:
        """Wall-clock time, ns since the Unix epoch, on the same time base as the deadlines."""
        return self._time_ns() + self._epoch_offset_ns
