"""The one period timeline: the LLC and the HLC stepped on one virtual clock, in the order a
real robot runs them.

Both shells are the daemons' own: the LLC's `LlcLink` (its node, its codec, its writer; the
thread loop is simply not started) over its tick loop, and the HLC's `HlcDaemon` (its node).
`Timeline.run_period(p)` runs PWM period p (N ticks from tick p · N) in time order:

1. the LLC's period boundary at tick p · N: it reads the command frames delivered by then,
   and its node steps (`LlcNode.boundary`);
2. the ticks of the period, stopping at the events inside it, in time order:
   - tick p · N + slot + 1: the tap holds the frame (sampled up to tick p · N + slot); the LLC
     writes the sensor frame;
   - a tick at which command bytes the HLC wrote have all arrived: the LLC takes them then
     (`LlcNode.ingest`), as the daemon's link thread does;
3. the HLC's step for frame p, when the frame has arrived (`Schedule.hlc_wake`): it reads,
   its node steps on that frame (`HlcNode.step`), it writes; the schedule is told when those
   bytes will have arrived (`Schedule.hlc_wrote`).

A `Schedule` says when things arrive: `EmulatedSchedule` from the emulated 115200 bps line (the
lockstep simulator and the protocol bench); the replays give the recorded times instead, and
run one side only. Same inputs, same bytes: nothing here reads a wall clock.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

from llc.clock import VirtualTime
from llc.frames import FrameRecord
from llc.runner import TickLoop

BOUNDARY, SENSOR, ARRIVAL = "boundary", "sensor", "arrival"
_ORDER = {BOUNDARY: 0, SENSOR: 1, ARRIVAL: 2}  # at one tick: the boundary, the sensor frame, arrivals


class HandOff(NamedTuple):
    tick: int
    kind: str  # BOUNDARY, SENSOR or ARRIVAL
    period: int  # the period the node steps it as
    sensor: int | None = None  # the sensor frame whose pots the node reads (None: the newest sent)

if TYPE_CHECKING:
    from hlc.daemon import HlcDaemon
    from llc.daemon import LlcLink
    from protocol.emulator import EmulatedLine


class Schedule:
    """When things happen on the timeline, and what a replay feeds. The base schedule has
    nothing happen; each use overrides what it drives."""

    def begin(self, period: int) -> None:
        """Before period `period`'s hand-offs (a replay loads what the period needs)."""

    def hand_offs(self, period: int) -> list[HandOff]:
        """The LLC's hand-offs to its node at ticks of this period's range: its boundary (at
        its first tick, unless a recorded real-time run's link thread was late or its tick
        thread behind), and the arrivals of command frames. Each names the period the node
        steps it as: this one, except in such a recording."""
        return []

    def feed(self, hand_off: HandOff) -> None:
        """Before the LLC reads for `hand_off` (a replay feeds what the recorded LLC read for it)."""

    def hlc_wake(self, period: int) -> int | None:
        """When (ns) the HLC reads for sensor frame `period` and steps; None: it does not."""
        return None

    def hlc_compute_ns(self, period: int) -> int:
        """How long after its read the HLC writes (its own computing time; 0 in virtual time)."""
        return 0

    def hlc_feed(self, period: int) -> None:
        """Before the HLC reads (a replay feeds what the recorded HLC read for that step)."""

    def hlc_wrote(self, period: int) -> None:
        """The HLC has written its frames of this step."""


class EmulatedSchedule(Schedule):
    """Arrivals on the emulated line: the HLC steps when sensor frame p's last byte is in, and
    the LLC takes the HLC's frames at the tick their last byte is in (a boundary takes what
    lands on it)."""

    def __init__(self, up: EmulatedLine, down: EmulatedLine, vt: VirtualTime, ticks_per_period: int,
                 tick_ns: int, hlc_delay_ns: int = 0) -> None:
        self.up, self.down, self.vt = up, down, vt
        self.n, self.tick_ns = ticks_per_period, tick_ns
        self.hlc_delay_ns = hlc_delay_ns  # the HLC's own time from wake to write (0: virtual)
        self._arrivals: list[int] = []  # ticks, oldest first

    def hand_offs(self, period: int) -> list[HandOff]:
        start, end = period * self.n, (period + 1) * self.n
        inside = [HandOff(t, ARRIVAL, period) for t in self._arrivals if start < t < end]
        self._arrivals = [t for t in self._arrivals if t >= end]
        return [HandOff(start, BOUNDARY, period), *inside]

    def hlc_wake(self, period: int) -> int | None:
        return max(self.vt.now_ns, self.up.busy_until_ns())

    def hlc_compute_ns(self, period: int) -> int:
        return self.hlc_delay_ns

    def hlc_wrote(self, period: int) -> None:
        landed = self.down.busy_until_ns()
        if landed > self.vt.now_ns:  # something was written
            self._arrivals.append(-(-landed // self.tick_ns))


class Timeline:
    def __init__(self, vt: VirtualTime, schedule: Schedule, *, llc: LlcLink | None = None,
                 loop: TickLoop | None = None, hlc: HlcDaemon | None = None,
                 consume: Callable[[FrameRecord], None] | None = None) -> None:
        if (llc is None) != (loop is None):
            raise ValueError("the LLC side needs both its link shell and its tick loop")
        self.vt = vt
        self.schedule = schedule
        self.llc, self.loop, self.hlc = llc, loop, hlc
        self.consume = consume
        if llc is not None:
            self.n = llc.n
            self.tick_ns = 1_000_000_000 // llc.clock.tick_hz
            self.sensor_tick = llc.tap.slot + 1  # within the period

    def run_period(self, period: int) -> None:
        self.schedule.begin(period)
        llc, loop, schedule = self.llc, self.loop, self.schedule
        if llc is not None and loop is not None:
            n, tick_ns = self.n, self.tick_ns
            start = period * n
            events = [HandOff(start + self.sensor_tick, SENSOR, period), *schedule.hand_offs(period)]
            for event in sorted(events, key=lambda e: (e.tick, _ORDER[e.kind])):
                self._ticks_to(loop, event.tick)
                self.vt.now_ns = event.tick * tick_ns
                if event.kind == SENSOR:
                    llc.send_sensor_frames()
                else:
                    schedule.feed(event)
                    llc.receive()
                    if event.kind == BOUNDARY:
                        llc.step_period(event.period, event.tick, event.sensor)
                    else:
                        llc.take_arrivals(event.period, event.tick, event.sensor)
                llc.writer.flush()
            self._ticks_to(loop, start + n)
        if self.hlc is not None:
            wake = self.schedule.hlc_wake(period)
            if wake is not None:
                self.hlc_step(period, wake)

    def hlc_step(self, period: int, at_ns: int) -> None:
        """The HLC's step for `period` at `at_ns`: read, step the node, write."""
        hlc = self.hlc
        assert hlc is not None
        self.vt.now_ns = at_ns
        self.schedule.hlc_feed(period)
        hlc.receive()
        self.vt.now_ns = at_ns + self.schedule.hlc_compute_ns(period)
        hlc.step(period)
        hlc.writer.flush()
        self.schedule.hlc_wrote(period)

    def _ticks_to(self, loop: TickLoop, tick: int) -> None:
        if tick > loop.next_tick:
            loop.run(tick - loop.next_tick, consume=self.consume)
