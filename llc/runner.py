"""The tick loop: the thin shell that joins a clock, a HAL and the scheduler core.

Per tick k: wait for k's deadline, take what other threads handed the tick (the node's
commit, an e-stop: `TickScheduler.take_hand_offs`), write the mask computed in tick k-1 (0
from a stop taken now), sample k's slot, step the core. A tick that starts more than one
period late is an overrun: counted, and still run (never skipped), and the next deadline
stays on the absolute schedule.

An optional slot hook (`on_slot=(slot, hook)`) is called as `hook(tick)` right after the core
has stepped the tick at that slot of every frame: once per frame, so the LLC daemon can hand
the frame's samples to its link thread the moment the last channel is in (the Figure 26 fix)
without a call per tick. The hook is real-time: it must not block, lock or do I/O.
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
SlotHook = Callable[[int], None]


@dataclass
class RunResult:
    ticks: int
    stopped_early: bool
    histogram: LatencyHistogram


class TickLoop:
    def __init__(self, scheduler: TickScheduler, hal: Hal, clock: Clock,
                 on_slot: tuple[int, SlotHook] | None = None) -> None:
        """Refuses (HalCapabilityError) a schedule the HAL cannot run: too fast a tick, too
        many channels in one slot, or every-tick sampling it cannot do. `on_slot`: see the
        module docstring; the slot is 0..N-1."""
        hal.check(scheduler.tick_hz, scheduler.max_channels_per_slot, scheduler.samples_every_tick)
        if on_slot is not None and not 0 <= on_slot[0] < scheduler.n:
            raise ValueError(f"on_slot: slot {on_slot[0]} is outside the frame 0..{scheduler.n - 1}")
        self.on_slot = on_slot
        self.scheduler = scheduler
        self.hal = hal
        self.clock = clock
        self.histogram = LatencyHistogram(clock.tick_ns)
        self.next_tick = 0
        # the tick the loop has begun, live (one store a tick): every tick after it has not begun,
        # so sees what another thread publishes now (the link thread logs that as its take)
        self.started_tick = -1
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
        take_hand_offs = sched.take_hand_offs
        channels = sched.channels
        step = sched.step
        frames = sched.frames
        n = sched.n
        last = n - 1
        # no hook: a slot that never occurs, so the tick pays one comparison and nothing more
        hook_slot, hook = self.on_slot if self.on_slot is not None else (-1, None)
        start = self.next_tick
        end = start + ticks
        tick = start
        stopped = False
        while tick < end:
            record(clock.wait(tick))
            self.started_tick = tick
            take_hand_offs(tick)  # the node's commit and a stop count from this tick's own mask
            write(tick, sched.output)
            chans = channels(tick)
            if chans:
                read(tick, chans, sched.raw)
            step(tick)
            slot = tick % n
            if slot == hook_slot and hook is not None:
                hook(tick)
            if slot == last:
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
