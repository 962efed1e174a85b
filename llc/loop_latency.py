"""The loop latency the LLC measures: sensor sample to the command computed from it.

Per period in which the LLC takes a new sensor-dependent command (FOOT_FORCES, JOINT_SETPOINTS:
`protocol.freshness`), one sample: from the tick that sampled the frame's last channel (the
frame's first tick plus the sensor slot) to the tick at which the LLC took the command (from
which the joints' laws read it at their own period starts). The command's age in periods is
counted beside it. Bounded memory: the newest `SAMPLES` samples make the percentiles.
"""

from __future__ import annotations

from typing import Any

from protocol.recent import RecentValues

SAMPLES = 1 << 16  # the newest ~14 minutes at 80 Hz


class LoopLatency:
    def __init__(self, tick_hz: int, ticks_per_period: int, sensor_slot: int) -> None:
        self.tick_hz = tick_hz
        self.n = ticks_per_period
        self.sensor_slot = sensor_slot
        self.samples = RecentValues(SAMPLES)  # in ticks
        self.ages: dict[int, int] = {}  # age in periods -> commands taken at that age
        self.last_ticks: int | None = None
        self.last_age: int | None = None
        self.last_frame: int | None = None  # the sensor frame of the newest command taken
        self.takes = 0  # samples so far (a reader notices a new take by it)
        self.last_taken_frame: int | None = None  # the sensor frame of the latest sample

    def taken(self, take_tick: int, take_period: int, frame_period: int) -> None:
        """A command computed from sensor frame `frame_period` taken at `take_tick`."""
        ticks = take_tick - (frame_period * self.n + self.sensor_slot)
        age = take_period - frame_period
        self.samples.append(ticks)
        self.ages[age] = self.ages.get(age, 0) + 1
        self.last_ticks, self.last_age = ticks, age
        self.takes += 1
        self.last_taken_frame = frame_period
        self.last_frame = frame_period if self.last_frame is None else max(self.last_frame, frame_period)

    def ms(self, ticks: int | None) -> float | None:
        return None if ticks is None else round(ticks * 1000.0 / self.tick_hz, 3)

    def percentile_ms(self, q: float) -> float | None:
        return self.ms(self.samples.percentile(q))

    def summary(self) -> dict[str, Any]:
        return {
            "loop_latency_p50_ms": self.percentile_ms(0.5),
            "loop_latency_p99_ms": self.percentile_ms(0.99),
            "loop_latency_max_ms": self.ms(self.samples.max()),
            "loop_latency_samples": len(self.samples),
            "command_ages": {str(age): count for age, count in sorted(self.ages.items())},
        }
