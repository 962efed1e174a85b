"""The tick loop: the thin shell that joins a clock, a HAL and the scheduler core.

Per tick k: wait for k's deadline, write the mask computed in tick k-1, sample k's slot,
step the core. A tick that starts more than one period late is an overrun: counted, and
still run (never skipped), and the next deadline stays on the absolute schedule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from hal.base import Hal
from llc.clock import Clock
from llc.frames import FrameRecord
from llc.latency import LatencyHistogram
from llc.scheduler import TickScheduler

FrameConsumer = Callable[[FrameRecord], None]


@dataclass
class RunResult:
    ticks: int
    stopped_early: bool
    histogram: LatencyHistogram


class TickLoop:
    def __init__(self, scheduler: TickScheduler, hal: Hal, clock: Clock) -> None:
        """Refuses (HalCapabilityError) a schedule the HAL cannot run: too fast a tick, too
        many channels in one slot, or every-tick sampling it cannot do."""
        hal.check(scheduler.tick_hz, scheduler.max_channels_per_slot, scheduler.samples_every_tick)
        self.scheduler = scheduler
        self.hal = hal
        self.clock = clock
        self.histogram = LatencyHistogram(clock.tick_ns)
        self.next_tick = 0
        self.stop_requested = False

    def request_stop(self) -> None:
        """Ask the loop to end at the next frame boundary (e.g. from a signal handler)."""
        self.stop_requested = True

    def run(self, ticks: int, consume: FrameConsumer | None = None) -> RunResult:
        """Run `ticks` ticks from where the last run stopped. `consume`, if given, is
        handed each completed frame right after its last tick (lockstep use), then the
        frame is released; without it frames wait in the queue for another consumer."""
        sched = self.scheduler
        hal = self.hal
        clock = self.clock
        record = self.histogram.record
        write = hal.write_outputs
        read = hal.read_channels
        channels = sched.channels
        step = sched.step
        frames = sched.frames
        last = sched.n - 1
        start = self.next_tick
        end = start + ticks
        tick = start
        stopped = False
        while tick < end:
            record(clock.wait(tick))
            write(tick, sched.output)
            chans = channels(tick)
            if chans:
                read(tick, chans, sched.raw)
            step(tick)
            if tick % sched.n == last:
                if consume is not None:
                    while (rec := frames.pop()) is not None:
                        consume(rec)
                        frames.release(rec)
                if self.stop_requested:
                    tick += 1
                    stopped = True
                    break
            tick += 1
        self.next_tick = tick
        return RunResult(ticks=tick - start, stopped_early=stopped, histogram=self.histogram)
