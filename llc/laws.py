"""Control laws the scheduler can run: the pluggable per-joint callable of the tick.

A law returns the extensor and flexor duty (percent) of a joint for the period that begins
at `tick`, or None to disable the joint (both valves off, no pretension). It runs inside
the tick (real-time): no I/O, no allocation beyond small tuples, no blocking. The scheduler
clamps and quantises what it returns; a NaN or out-of-range duty is counted, never driven.
The spring-like position controller of a later issue is one more implementation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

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


class OpenLoopDuty:
    """Externally commanded duties, newest wins: one value per valve.

    `command()` is the writer's side (the link, a test, a duty file); the law reads whatever
    is there when the joint's period begins, so a duty change takes effect at that joint's
    next period start. Element writes of a list are atomic in CPython, so the writer may be
    another thread. Duties start at 0 and joints start enabled.
    """

    def __init__(self, valve_of_joint: Sequence[tuple[int, int]], valves: int) -> None:
        self._valves = tuple(valve_of_joint)
        self._duty = [0.0] * valves
        self._enabled = [True] * len(self._valves)

    def command(self, duties: Sequence[float]) -> None:
        """Set every valve's duty (percent). Not validated here: the scheduler clamps."""
        if len(duties) != len(self._duty):
            raise ValueError(f"expected {len(self._duty)} duties, got {len(duties)}")
        for valve, value in enumerate(duties):
            self._duty[valve] = value

    def set_enabled(self, joint: int, enabled: bool) -> None:
        self._enabled[joint] = enabled

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        if not self._enabled[joint]:
            return None
        ext, flex = self._valves[joint]
        return self._duty[ext], self._duty[flex]


class DutySchedule:
    """Duties by period index from a table of rows (period, duty of every valve), as in the
    `--duty-file` CSV of the contracts: a row holds from its period until the next row."""

    def __init__(self, rows: Sequence[tuple[int, Sequence[int]]],
                 valve_of_joint: Sequence[tuple[int, int]]) -> None:
        ordered = sorted(rows, key=lambda row: row[0])
        self._starts = [row[0] for row in ordered]
        self._rows = [tuple(row[1]) for row in ordered]
        self._valves = tuple(valve_of_joint)
        self._cursor = [0] * len(self._valves)  # per joint: row index in force

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        index = self._cursor[joint]
        # periods only move forward, so the cursor only moves forward: O(1) per call
        while index + 1 < len(self._starts) and self._starts[index + 1] <= period:
            index += 1
        self._cursor[joint] = index
        if not self._starts or period < self._starts[index]:
            return 0.0, 0.0
        row = self._rows[index]
        ext, flex = self._valves[joint]
        return float(row[ext]), float(row[flex])


class TriangleSweep:
    """A demonstration open-loop pattern: each joint's extensor and flexor duties follow
    antiphase triangle waves between `low` and `high`, staggered from joint to joint, so
    that every valve's duty changes period by period and every plant moves."""

    def __init__(self, joints: int, pwm_hz: int, sweep_s: float = 2.0,
                 low: float = 20.0, high: float = 80.0) -> None:
        periods = max(2, round(sweep_s * pwm_hz))
        span = high - low
        wave = []
        for k in range(periods):
            phase = k / periods
            tri = 2 * phase if phase < 0.5 else 2 * (1 - phase)
            wave.append(low + span * tri)
        self._wave = tuple(wave)
        self._offset = tuple(j * periods // max(joints, 1) for j in range(joints))
        self._half = periods // 2

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        wave = self._wave
        k = (period + self._offset[joint]) % len(wave)
        return wave[k], wave[(k + self._half) % len(wave)]
