"""Valve-curve calibration on hardware: a joint held in a fixture, a load cell in line with its
cylinder, both valves swept through the HAL (seed section 4.2).

The seed measured its valve curves on a load-cell stand: cylinder fixed, force on a load cell, duty
stepped. `LoadCellStand` does that through any HAL backend the LLC runs on: the LLC's own
tick scheduler and pulse scheme (`llc.pulse_scheme`), a law that drives only the valve being
measured (every other joint disabled, so every other valve is de-energized), the load cell
read as one more analog channel (`calibration.load_cell_channel`, which the slot table must
sample). For each duty, ascending: `settle_periods` to reach steady state, then the mean of
the load-cell samples over `average_periods` whole periods; the force is
(counts - offset) x newtons_per_count, positive pushing (the extensor's direction), and its
F/F_max the measured valve's side of it over supply pressure x that side's piston area — the
seed's normalisation, the one the LLC's law inverts. The slot table samples the load cell once
per frame, at one phase of the PWM ripple: its amplifier must low-pass well below the PWM
frequency (the usual load-cell amplifier's 10 Hz does) or the mean is biased by the ripple.
The two sides are measured one after the other with a vent (every valve off for
`settle_periods`) between them.

A functional core: the clock is injected (a `VirtualClock` in tests, the real-time clock on
the robot), nothing here prompts or prints; `robot3 calibrate valves --hal NAME --joint J`
is the shell. Valves end de-energized however a run ends (the HAL's own safe state on close
is the caller's, as for every LLC shell).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from config.schema import Robot3Config
from config.slots import build_slot_plan
from hal.base import Hal
from llc.clock import Clock
from llc.errors import LlcError
from llc.frames import FrameRecord
from llc.laws import Duty
from llc.runner import TickLoop
from llc.scheduler import TickScheduler


class StandError(LlcError, ValueError):
    """The stand cannot run as configured; the message says why."""


class _OneValve:
    """The law of a stand run: joint `joint`'s valves at `command` (extensor %, flexor %), every
    other joint disabled. The stand changes `command` between runs (not during a frame)."""

    def __init__(self, joint: int) -> None:
        self.joint = joint
        self.command: Duty = None

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        return self.command if joint == self.joint else None


@dataclass(frozen=True)
class JointCurves:
    joint: str
    extensor_valve: int
    flexor_valve: int
    duties: tuple[float, ...]
    extensor: tuple[float, ...]  # F / F_max at each duty
    flexor: tuple[float, ...]


class LoadCellStand:
    def __init__(self, cfg: Robot3Config, hal: Hal, clock: Clock) -> None:
        cal = cfg.calibration
        if cal.load_cell_channel < 0:
            raise StandError("calibration.load_cell_channel is not set: say which analog channel "
                             "the load cell is wired to")
        if cal.load_cell_channel >= cfg.robot.adc.channels:
            raise StandError(f"calibration.load_cell_channel {cal.load_cell_channel} is outside the "
                             f"ADC's {cfg.robot.adc.channels} channels")
        plan = build_slot_plan(cfg)
        if not any(cal.load_cell_channel in chans for chans in plan.slot_channels):
            raise StandError(f"the slot table never samples channel {cal.load_cell_channel} (the load "
                             "cell): put it in llc.slots")
        self.cfg = cfg
        self.channel = cal.load_cell_channel
        self.n_per_count = cal.load_cell_newtons_per_count
        self.offset = cal.load_cell_offset_counts
        self.settle = cal.settle_periods
        self.average = cal.average_periods
        self.hal = hal
        self.clock = clock
        self.supply = cfg.sim.pneumatics.supply_pa  # what the LLC's law normalises by
        self._samples: list[int] = []
        self._collect = False

    def _frame(self, rec: FrameRecord) -> None:
        if self._collect:
            ch = self.channel
            for i in range(rec.samples):
                if rec.adc_channel[i] == ch:
                    self._samples.append(rec.adc_raw[i])

    def measure(self, joint_name: str, duties: Sequence[float],
                progress: Callable[[int, int], None] | None = None) -> JointCurves:
        """Both valves of `joint_name` over `duties` (%, ascending). The HAL must be open."""
        names = [j.name for j in self.cfg.robot.joints]
        if joint_name not in names:
            raise StandError(f"no joint {joint_name!r} (one of {', '.join(names)})")
        if list(duties) != sorted(duties) or not all(0.0 <= d <= 100.0 for d in duties):
            raise StandError("duties must be ascending within 0..100 %")
        joint = names.index(joint_name)
        jc = self.cfg.robot.joints[joint]
        law = _OneValve(joint)
        scheduler = TickScheduler.from_config(self.cfg, law)
        loop = TickLoop(scheduler, self.hal, self.clock)
        n = scheduler.n
        total, done = 2 * len(duties), 0
        sides: list[list[float]] = []
        try:
            for side, area in ((0, jc.cylinder.extensor_area_m2), (1, jc.cylinder.flexor_area_m2)):
                law.command = None  # vent: both chambers exhausted before the sweep
                loop.run(self.settle * n, consume=self._frame)
                fmax = self.supply * area
                out: list[float] = []
                for d in duties:
                    law.command = (float(d), 0.0) if side == 0 else (0.0, float(d))
                    loop.run(self.settle * n, consume=self._frame)
                    self._samples, self._collect = [], True
                    loop.run(self.average * n, consume=self._frame)
                    self._collect = False
                    if not self._samples:
                        raise StandError(f"no load-cell samples on channel {self.channel}")
                    counts = sum(self._samples) / len(self._samples)
                    force = (counts - self.offset) * self.n_per_count
                    push = force if side == 0 else -force
                    out.append(min(1.0, max(0.0, push / fmax)))
                    done += 1
                    if progress is not None:
                        progress(done, total)
                sides.append(out)
        finally:
            law.command = None
            scheduler.estop()
            self.hal.safe_state()  # de-energized now, whatever happened
        return JointCurves(joint_name, jc.extensor_valve, jc.flexor_valve, tuple(float(d) for d in duties),
                           tuple(sides[0]), tuple(sides[1]))
