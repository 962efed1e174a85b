"""Control laws the scheduler can run: the pluggable per-joint callable of the tick.

A law returns the extensor and flexor duty (percent) of a joint for the period that begins
at `tick`, or None to disable the joint (both valves off, no pretension). It runs inside
the tick (real-time): no I/O, no allocation beyond small tuples, no blocking. The scheduler
clamps and quantises what it returns; a NaN or out-of-range duty is counted, never driven.
The LLC's law under HLC command is `llc.control.commanded.CommandedLaw` (open-loop joints through
`OpenLoopDuty`, position joints through the spring law).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

from llc.commits import Staging

if TYPE_CHECKING:
    from config.schema import Robot3Config

Duty = tuple[float, float] | None


class ControlLaw(Protocol):
    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        """Duty of `joint` for its `period`-th period (0-based), beginning at `tick`.

        `raw` holds the latest raw count of every channel; the joint's own channels were
        sampled during the frame that just ended. Real-time.
        """
        ...


class ConstantDuty:
    """The same duty for every period: one (extensor, flexor) pair per joint."""

    def __init__(self, duties: Sequence[tuple[float, float]]) -> None:
        self._duties = tuple((float(e), float(f)) for e, f in duties)

    @classmethod
    def uniform(cls, joints: int, extensor: float, flexor: float) -> ConstantDuty:
        return cls([(extensor, flexor)] * joints)

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        return self._duties[joint]


class OpenLoopDuty(Staging):
    """Externally commanded duties, newest wins: the LLC's law under HLC command (DUTY_CYCLES
    and each joint's mode), or a test's or a tool's.

    The writer (the link thread) calls `publish` (or `publish_safe`): it prepares the snapshot
    and hands it over (at once, or staged for the tick to adopt, `llc.commits.Staging`); the
    tick thread calls `duty`, which is one attribute read and one tuple index. A joint in open-loop mode gets
    (extensor %, flexor %) from valves `extensor_valve`/`flexor_valve` of the newest
    DUTY_CYCLES, or 0/0 before the first one; any other joint, and every joint while the link
    is safe (no session, watchdog), gets None: disabled, both valves de-energized and no
    pretension. Not 0/0: under `predicted` PWM an enabled joint at 0 % is still pretensioned
    (energized D ticks before each period), so only "disabled" is the all-valves-off state.
    A new snapshot takes effect at each joint's next period start, within one PWM period.
    """

    def __init__(self, valve_of_joint: Sequence[tuple[int, int]]) -> None:
        self.valve_of_joint = tuple(valve_of_joint)
        self.snapshot: tuple[Duty, ...] | None = None  # the tick's; None: safe (every joint disabled)
        self.latest: tuple[Duty, ...] | None = None  # the newest handed over (link side)
        self.publications = 0

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> OpenLoopDuty:
        return cls([(j.extensor_valve, j.flexor_valve) for j in cfg.robot.joints])

    def snapshot_for(self, duties: Sequence[int] | None, open_loop: Sequence[bool]) -> tuple[Duty, ...]:
        """The snapshot of `duties` by valve (None: none received yet) for the joints
        `open_loop[j]` marks as in open-loop mode. Pure."""
        snap: list[Duty] = []
        for joint, (ext, flex) in enumerate(self.valve_of_joint):
            if not open_loop[joint]:
                snap.append(None)
            elif duties is None:
                snap.append((0.0, 0.0))
            else:
                snap.append((float(duties[ext]), float(duties[flex])))
        return tuple(snap)

    def publish(self, duties: Sequence[int] | None, open_loop: Sequence[bool]) -> None:
        """New commanded state (link thread; `snapshot_for`). Not real-time."""
        self.latest = self.snapshot_for(duties, open_loop)
        self.publications += 1
        self.hand_over(self.install, self.latest)

    def publish_safe(self) -> None:
        self.latest = None
        self.publications += 1
        self.hand_over(self.install, None)

    def install(self, snapshot: tuple[Duty, ...] | None) -> None:
        """One store: the tick sees the old tuple or the new one. Real-time."""
        self.snapshot = snapshot

    @property
    def safe(self) -> bool:
        return self.snapshot is None

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        """Real-time: one attribute read, one index."""
        snap = self.snapshot
        return None if snap is None else snap[joint]
