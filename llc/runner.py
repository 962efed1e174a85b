"""The tick loop: the thin shell that joins a clock, a HAL and the scheduler core.

Per tick k: wait for k's deadline, take what other threads handed the tick (the node's
commit, an e-stop: `TickScheduler.take_hand_offs`), write the mask computed in tick k-1 (0
from a stop taken now), sample k's slot, step the core. Deadlines stay on the absolute
schedule.

A late tick behaves like a late interrupt (`late_skip_ticks`, `llc.late_skip_ticks` in the
config). A tick that starts `late_skip_ticks` whole tick periods or more after its deadline
has lost its slot: running it and every tick after it back to back, as a loop that never
skips does, would write their masks in a burst of microseconds (a 5 ms stall: 40 ticks of
valve edges at once) and sample their channels late under their own ticks' stamps. Instead
the loop skips to the tick whose slot the clock is in, as a masked hardware interrupt fires
once when it is unmasked: each skipped tick writes nothing (the outputs hold the last mask
written), samples nothing, runs no law, and the pulse engine steps through it
(`TickScheduler.skip`), so every edge after the stall falls where absolute time puts it. The
frame records a skipped tick with the mask the outputs held and no sample, so `/llc/ticks`
stays contiguous; each stall is one row of `skips` (first tick, ticks skipped, lateness),
a bounded ring the link thread drains into the log's events and `/llc/status`. The
histogram records the stall's lateness once, at its first tick. 0 never skips.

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


class SkipLog:
    """The stalls the loop skipped, newest `capacity`: a preallocated ring the tick thread
    writes (three stores and a count) and another thread reads by `written` (it notices
    rows it lost when `written` runs more than `capacity` ahead of what it read)."""

    def __init__(self, capacity: int = 256) -> None:
        self.capacity = capacity
        self.first_tick = [0] * capacity
        self.ticks = [0] * capacity
        self.late_ns = [0] * capacity
        self.written = 0  # rows written so far; stored last, after the row
        self.skipped_ticks = 0  # every tick skipped, all stalls

    def add(self, first_tick: int, ticks: int, late_ns: int) -> None:
        """Real-time: stores into preallocated lists only."""
        i = self.written % self.capacity
        self.first_tick[i] = first_tick
        self.ticks[i] = ticks
        self.late_ns[i] = late_ns
        self.skipped_ticks += ticks
        self.written += 1

    def rows(self, since: int, end: int) -> list[tuple[int, int, int]]:
        """(first tick, ticks, late ns) of rows `since`..`end` still held (not real-time). The
        reader reads `written` once and passes it as `end`: the tick may add rows meanwhile,
        which the next read then gets."""
        start = max(since, end - self.capacity)
        return [(self.first_tick[k % self.capacity], self.ticks[k % self.capacity],
                 self.late_ns[k % self.capacity]) for k in range(start, end)]


@dataclass
class RunResult:
    ticks: int
    stopped_early: bool
    histogram: LatencyHistogram
    skipped_ticks: int = 0  # of all runs so far (the loop's SkipLog)
    skip_events: int = 0


class TickLoop:
    def __init__(self, scheduler: TickScheduler, hal: Hal, clock: Clock,
                 on_slot: tuple[int, SlotHook] | None = None, late_skip_ticks: int = 0) -> None:
        """Refuses (HalCapabilityError) a schedule the HAL cannot run: too fast a tick, too
        many channels in one slot, or every-tick sampling it cannot do. `on_slot`: see the
        module docstring; the slot is 0..N-1. `late_skip_ticks`: the skip policy's bound in
        tick periods (module docstring), 0 never skips."""
        if late_skip_ticks < 0:
            raise ValueError(f"late_skip_ticks must be >= 0, got {late_skip_ticks}")
        self.late_skip_ticks = late_skip_ticks
        self.skips = SkipLog()
        # ticks below this are skipped: a stall's skip goes on across `run` calls (a daemon's
        # chunk, a replay's period), as one interrupt would
        self.resume_tick = 0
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
        tick_ns = clock.tick_ns
        # lateness at which a tick is skipped; never, without the policy
        skip_ns = self.late_skip_ticks * tick_ns if self.late_skip_ticks else 1 << 62
        skips, skip = self.skips, sched.skip
        resume = self.resume_tick  # ticks below it are skipped: the clock is in a later slot
        write = hal.write_outputs
        read = hal.read_channels
        take_hand_offs = sched.take_hand_offs
        slot_channels = sched.slot_channels  # what `sched.channels(tick)` returns, by slot
        step = sched.step_taken  # the hand-offs taken before the write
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
            if tick >= resume:
                late = clock.wait(tick)
                record(late)
                if late >= skip_ns:  # its slot is gone: skip to the slot the clock is in
                    resume = tick + late // tick_ns
                    skips.add(tick, resume - tick, late)
            self.started_tick = tick
            slot = tick % n
            if tick < resume:
                skip(tick, hal.last_mask)  # what the outputs hold: the mask written last
            else:
                take_hand_offs(tick)  # the node's commit and a stop count from this tick's own mask
                write(tick, sched.output)
                chans = slot_channels[slot]
                if chans:
                    read(tick, chans, sched.raw)
                step(tick)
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
        self.resume_tick = resume
        return RunResult(ticks=tick - start, stopped_early=stopped, histogram=self.histogram,
                         skipped_ticks=skips.skipped_ticks, skip_events=skips.written)
