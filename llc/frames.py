"""Scheduler frames and the bounded hand-off that carries them out of the tick.

A frame is the N consecutive ticks of one pass through the slot table: every tick's
written valve mask and every analog sample with its tick, i.e. exactly the pinned
`/llc/ticks` record. The tick path fills a preallocated `FrameRecord`; at the frame's end
it is handed to `FrameQueue` without waiting. A consumer that falls behind makes the queue
drop frames, and the drops are counted; the tick never blocks.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

DISABLED = 255  # a valve's duty slot when its joint is disabled


@dataclass
class FrameRecord:
    """One frame. Lists are preallocated and reused; `samples` says how many are valid."""

    ticks_per_period: int
    sample_capacity: int
    first_tick: int = 0
    tick_hz: int = 0
    samples: int = 0
    valve_mask: list[int] = field(default_factory=list)
    adc_channel: list[int] = field(default_factory=list)
    adc_raw: list[int] = field(default_factory=list)
    adc_tick: list[int] = field(default_factory=list)
    valves: int = 48
    # per valve: the duty (%) the law commanded at the joint's period start in this frame,
    # DISABLED when the joint was off (or its period did not start in this frame)
    duty: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.duty = [DISABLED] * self.valves
        self.valve_mask = [0] * self.ticks_per_period
        self.adc_channel = [0] * self.sample_capacity
        self.adc_raw = [0] * self.sample_capacity
        self.adc_tick = [0] * self.sample_capacity

    def copy(self) -> FrameRecord:
        """A detached copy (not for the tick path)."""
        out = FrameRecord(self.ticks_per_period, self.samples, self.first_tick, self.tick_hz)
        out.samples = self.samples
        out.valve_mask = list(self.valve_mask)
        out.adc_channel = self.adc_channel[: self.samples]
        out.adc_raw = self.adc_raw[: self.samples]
        out.adc_tick = self.adc_tick[: self.samples]
        out.valves = self.valves
        out.duty = list(self.duty)
        return out


class FrameQueue:
    """Single producer (the tick), single consumer. `capacity` records exist in all.

    The producer always owns one record to fill. At the end of a frame it pushes that
    record and takes a free one; with no free record, the frame is dropped (counted) and
    its record refilled. `deque.append`/`popleft` are atomic in CPython, so the consumer
    may be another thread; neither side ever waits for the other.
    """

    def __init__(self, capacity: int, ticks_per_period: int, sample_capacity: int, valves: int = 48) -> None:
        if capacity < 2:
            raise ValueError("capacity must be >= 2")
        self._free: deque[FrameRecord] = deque(
            FrameRecord(ticks_per_period, sample_capacity, valves=valves) for _ in range(capacity - 1)
        )
        self._ready: deque[FrameRecord] = deque()
        self.filling = FrameRecord(ticks_per_period, sample_capacity, valves=valves)
        self.pushed = 0
        self.dropped = 0

    def push(self) -> FrameRecord:
        """Hand over the filled record; return the record to fill next. Real-time."""
        if self._free:
            self._ready.append(self.filling)
            self.filling = self._free.popleft()
            self.pushed += 1
        else:
            self.dropped += 1
        return self.filling

    def pop(self) -> FrameRecord | None:
        """The oldest complete frame, or None. Give it back with `release` when done."""
        return self._ready.popleft() if self._ready else None

    def release(self, record: FrameRecord) -> None:
        self._free.append(record)

    def drain(self) -> list[FrameRecord]:
        """Detached copies of every ready frame, releasing them (for tests and tools)."""
        out = []
        while (rec := self.pop()) is not None:
            out.append(rec.copy())
            self.release(rec)
        return out

    @property
    def ready(self) -> int:
        return len(self._ready)
