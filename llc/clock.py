"""Two clocks behind one interface: the scheduler's time base.

`wait(tick)` returns when tick `tick` may start and reports how late that is. The virtual
clock never waits and is never late: simulated time is the tick count, so a run is fully
deterministic and goes as fast as the work allows. The real-time clock (`llc.rtclock`)
keeps absolute deadlines on `time.perf_counter_ns`.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod


class Clock(ABC):
    def __init__(self, tick_hz: int) -> None:
        if tick_hz <= 0:
            raise ValueError("tick_hz must be > 0")
        self.tick_hz = tick_hz
        self.tick_ns = 1_000_000_000 // tick_hz

    @abstractmethod
    def start(self) -> None:
        """Tick 0 starts now (not real-time)."""

    @abstractmethod
    def wait(self, tick: int) -> int:
        """Block until tick `tick`'s deadline; return how late it starts, in ns (>= 0)."""

    @abstractmethod
    def now_ns(self) -> int:
        """The current time, ns since the Unix epoch (simulated time for the virtual clock)."""


class VirtualClock(Clock):
    """Simulated time: the run's wall-clock start plus tick * tick period.

    `now_ns` follows the last tick waited for, so a log's times start at the real start of
    the run (never 1970) and advance exactly one tick period per tick.
    """

    def __init__(self, tick_hz: int, epoch_ns: int | None = None) -> None:
        super().__init__(tick_hz)
        self.epoch_ns = time.time_ns() if epoch_ns is None else epoch_ns
        self.tick = 0

    def start(self) -> None:
        self.tick = 0

    def wait(self, tick: int) -> int:
        self.tick = tick
        return 0

    def now_ns(self) -> int:
        return self.epoch_ns + self.tick * 1_000_000_000 // self.tick_hz


class VirtualTime:
    """The one clock of a lockstep run or a replay, in ns since its start: every shell (the
    link, the line emulator, the log) reads it by calling it, the loop sets `now_ns`."""

    def __init__(self, now_ns: int = 0) -> None:
        self.now_ns = now_ns

    def __call__(self) -> int:
        return self.now_ns


class StallingVirtualClock(VirtualClock):
    """Simulated time with stalls: tick `t` of `stalls`
    ({first tick: ticks skipped}) starts that many tick periods late, so the loop skips them
    (`llc.runner`'s skip policy): a replay repeats a run's recorded stalls, a test injects some."""

    def __init__(self, tick_hz: int, epoch_ns: int | None, stalls: dict[int, int]) -> None:
        super().__init__(tick_hz, epoch_ns)
        self.stalls = dict(stalls)

    def wait(self, tick: int) -> int:
        late = super().wait(tick)
        skipped = self.stalls.get(tick)
        return late if skipped is None else skipped * self.tick_ns
