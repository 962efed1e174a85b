"""Scheduler frames and the bounded hand-off that carries them out of the tick.

A frame is the N consecutive ticks of one pass through the slot table: every tick's
written valve mask and every analog sample with its tick, i.e. exactly the pinned
`/llc/ticks` record. The tick path fills a preallocated `FrameRecord`; at the frame's end
it is handed to `FrameQueue` without waiting. A consumer that falls behind makes the queue
drop frames, and the drops are counted; the tick never blocks.

Besides the pinned record, a frame carries what the law did per joint in the period that
began in it (`/llc/joints`): its mode, set-point, torque, velocity estimate and fault, written
in the tick that ran the law (`FrameRecord.mode` and below; `llc.scheduler` and the law's
optional `record` hook).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from mcaplog.topics import DUTY_DISABLED

DISABLED = DUTY_DISABLED  # a valve's duty slot when its joint is disabled (as `/llc/joints` logs it)
NAN = float("nan")  # a per-joint float the law did not have this period (one object, never allocated)

# A law's optional hook, `law.record_joint(joint, mode, setpoint, torque, velocity, fault)`: the
# scheduler calls it in the tick that ran `law.duty` for `joint`, right after it (not after a
# raise), with the filling frame's per-joint lists (`FrameRecord.mode` ...), and the law stores
# element `joint` of each: what it did in that period. Real-time: stores only, no allocation.
# Looked up once when the scheduler is built (`getattr(law, "record_joint", None)`): a law
# without it needs nothing, and the scheduler records mode 0 (duty None) or 1 for it.
LawRecord = Callable[[int, list[int], list[float], list[float], list[float], list[int]], None]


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
    joints: int = 0
    # per joint, what the law did in the period that began in this frame, written in the tick
    # that ran it (`LawRecord`): the law's mode (`llc.control.joint_law.MODE_*`: 0 disabled,
    # 1 open-loop, 2 position, 3 position + feed-forward; a law without the hook gets 0 or 1
    # from its duty), set-point (rad), torque after the limits (N m), velocity estimate
    # (rad/s) and latched fault (`FAULT_*`, 0 none); NaN where the law had none. Not reset per
    # frame (that would cost the tick): every joint's period begins once in every frame from
    # its first one on (in every tick with `continuous` PWM: the last one stands, as for
    # `duty`), so each frame's values are that frame's; a joint whose first period begins
    # after frame 0 keeps a fresh record's mode 0, NaN, fault 0 there.
    mode: list[int] = field(default_factory=list)
    setpoint: list[float] = field(default_factory=list)
    torque: list[float] = field(default_factory=list)
    velocity: list[float] = field(default_factory=list)
    fault: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.duty = [DISABLED] * self.valves
        n = self.joints
        self.mode, self.fault = [0] * n, [0] * n
        self.setpoint, self.torque, self.velocity = [NAN] * n, [NAN] * n, [NAN] * n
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
        out.joints = self.joints
        out.mode, out.fault = list(self.mode), list(self.fault)
        out.setpoint, out.torque, out.velocity = list(self.setpoint), list(self.torque), list(self.velocity)
        return out


class FrameQueue:
    """Single producer (the tick), single consumer. `capacity` records exist in all.

    The producer always owns one record to fill. At the end of a frame it pushes that
    record and takes a free one; with no free record, the frame is dropped (counted) and
    its record refilled. `deque.append`/`popleft` are atomic in CPython, so the consumer
    may be another thread; neither side ever waits for the other.
    """

    def __init__(self, capacity: int, ticks_per_period: int, sample_capacity: int, valves: int = 48,
                 joints: int = 0) -> None:
        if capacity < 2:
            raise ValueError("capacity must be >= 2")
        self._free: deque[FrameRecord] = deque(
            FrameRecord(ticks_per_period, sample_capacity, valves=valves, joints=joints)
            for _ in range(capacity - 1)
        )
        self._ready: deque[FrameRecord] = deque()
        self.filling = FrameRecord(ticks_per_period, sample_capacity, valves=valves, joints=joints)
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
