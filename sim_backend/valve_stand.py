"""The valve valve stand on the simulator: every joint held still, each valve's steady force.

`robot3 calibrate valves` on the simulator (seed section 4.2: a valve curve per valve,
measured with the joint held still). The robot's own 48 valves and chambers
(`sim_backend.pneumatics`, with its valve-to-valve spread when `sim.valve_variability` > 0)
with every joint clamped at mid-range (q fixed, q̇ = 0: a rigid fixture), each valve driven by
simple PWM at `llc.pwm_hz` with its own duty (energized for the first round(duty) percent of
each period), the other chamber of its joint vented, or (`run(..., llc=True)`) by the LLC's
own scheduler and quantiser, with or without its duty dithering. The steady normalised force
of a valve is its chamber's mean gauge pressure over 100 whole periods once two successive
20-period blocks agree for every valve (the big rear chambers of slow valves take over two
seconds), over supply: at a fixed joint angle force = p A, so p / p_supply is F / F_max, the
seed's normalisation.

All 48 chambers are measured in one run: with the supply network off (the default) chambers do
not interact, so this equals 48 separate runs; with `sim.pneumatics` cross-talk on, the
valves' mutual draw is part of what is measured, as on a real manifold.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from config.schema import PulseScheme, Robot3Config
from llc.frames import DISABLED
from llc.laws import ConstantDuty
from llc.scheduler import TickScheduler
from sim_backend.pneumatics import Pneumatics

# The steady force: blocks of BLOCK_PERIODS whole periods until two successive blocks agree
# within SETTLED (F / F_max) for every valve (at most MAX_PERIODS: the big rear chambers of
# slow valves take over two seconds to within 1e-3), then the mean over AVERAGE_PERIODS more.
# 20 and 100 periods hold whole dither cycles to 1/20 % and 1/100 % of duty: through the
# LLC with `llc.duty_dither` on, the mean driven duty over the averaging window is within
# 1/100 % of the command (sigma-delta: the residual stays in [-0.5, 0.5)).
BLOCK_PERIODS = 20
SETTLED = 1e-3
MAX_PERIODS = 400
AVERAGE_PERIODS = 100


@dataclass(frozen=True)
class StandResult:
    force: tuple[float, ...]  # F / F_max per valve, steady state
    duty: tuple[float, ...]  # the duty (%) each valve ran at: whole percent, or through the
    # LLC the mean of the whole percents it drove over the periods the force is averaged over


class ValveStand:
    def __init__(self, cfg: Robot3Config) -> None:
        self.cfg = cfg
        self.tick_hz = cfg.llc.tick_hz
        self.n = cfg.llc.ticks_per_period
        self.step = cfg.llc.tick_hz // cfg.sim.mechanics_hz
        self.valves = cfg.robot.valves
        joints = cfg.robot.joints
        self.q = np.array([(j.min_rad + j.max_rad) / 2.0 for j in joints])
        self.qd = np.zeros(len(joints))
        self.chamber = [0] * self.valves  # chamber index (chamber_pressures_pa order) of each valve
        for k, j in enumerate(joints):
            self.chamber[j.extensor_valve] = k
            self.chamber[j.flexor_valve] = len(joints) + k
        self.valve_of_joint = [(j.extensor_valve, j.flexor_valve) for j in joints]
        self.supply = cfg.sim.pneumatics.supply_pa
        self.periods_run = 0  # of the last run (until steady)
        self._pn: Pneumatics | None = None  # the last run's air, for a warm start
        self._pn_tick = 0  # ... and its tick at the end of that run

    def run(self, duties: Sequence[float], *, llc: bool = False, dither: bool = False,
            warm: bool = False, pulse_scheme: PulseScheme = "simple") -> StandResult:
        """Every valve at its own duty (%) until steady; the normalised force of each.

        Default: the stand's own simple PWM at round(duty) percent (each period energized for
        the first round(duty) percent of it). `llc=True`: the valves are driven by the LLC's
        scheduler (simple PWM, a constant law of these float duties), so the LLC's quantiser
        decides what each period drives: whole-percent rounding, or with `dither` its
        sigma-delta duty dithering (`llc.duty_dither`, llc/scheduler.py). `warm`: the chambers
        start where the last run left them instead of vented (the same steady state, sooner,
        when duties only step a little: a sweep). `pulse_scheme` (through the LLC only): the
        scheme the scheduler drives the valves with — each scheme has its own curve
        (`sim_backend.joint_study` measures simple and predicted PWM's)."""
        if len(duties) != self.valves:
            raise ValueError(f"{len(duties)} duties for {self.valves} valves")
        n = self.n
        masks = [0] * n  # the stand's own: the mask at each tick of the period
        ticks = [round(min(100.0, max(0.0, d)) * n / 100.0) for d in duties]  # energized ticks
        sched: TickScheduler | None = None
        if llc:
            llc_cfg = dataclasses.replace(self.cfg.llc, pulse_scheme=pulse_scheme, duty_dither=dither)
            law = ConstantDuty([(duties[e], duties[f]) for e, f in self.valve_of_joint])
            sched = TickScheduler.from_config(dataclasses.replace(self.cfg, llc=llc_cfg), law)
        else:
            for k, on in enumerate(ticks):
                for t in range(on):
                    masks[t] |= 1 << k
        if warm and self._pn is not None:
            pn, base = self._pn, self._pn_tick
        else:
            pn, base = Pneumatics.from_config(self.cfg), 0
            pn.reset(self.q)
        block = BLOCK_PERIODS * n
        acc = np.zeros(2 * len(self.q))
        driven = np.zeros(self.valves)  # through the LLC: sum of the whole percents driven
        periods = 0  # ... over this many periods of each valve (in the averaging window)
        previous: np.ndarray | None = None
        averaging = False
        samples = 0
        last = -1
        tick = 0
        end = MAX_PERIODS * n
        while tick < end:
            if sched is None:
                mask = masks[tick % n]
            else:
                mask = sched.output  # as the LLC's shell: write the mask, then step
                sched.step(tick)
            if mask != last:
                pn.set_valves(base + tick, mask)
                last = mask
            tick += 1
            if tick % self.step == 0:
                pn.advance(base + tick, self.q, self.qd)
                acc += pn.chamber_pressures_pa()
                samples += 1
            if sched is not None and tick % n == 0:  # a frame closed: each law ran once in it
                while (rec := sched.frames.pop()) is not None:
                    if averaging and DISABLED not in rec.duty:
                        driven += rec.duty
                        periods += 1
                    sched.frames.release(rec)
            if not averaging and tick % block == 0:  # a block of whole periods: steady yet?
                mean = acc / samples / self.supply
                if previous is not None and float(np.max(np.abs(mean - previous))) < SETTLED:
                    averaging = True
                    end = tick + AVERAGE_PERIODS * n
                    acc, samples = np.zeros_like(acc), 0
                else:
                    previous, acc, samples = mean, np.zeros_like(acc), 0
        if averaging:
            mean = acc / samples / self.supply
        # else never settled in MAX_PERIODS: the last block's mean
        self.periods_run = tick // n
        self._pn, self._pn_tick = pn, base + tick
        force = tuple(float(min(1.0, max(0.0, mean[c]))) for c in self.chamber)
        if sched is None:
            duty = tuple(float(round(t * 100 / n)) for t in ticks)
        else:
            duty = tuple(float(d) for d in (driven / periods if periods else driven))
        return StandResult(force, duty)


def measure_curves(cfg: Robot3Config, duties: Sequence[int],
                   progress: Callable[[int, int], None] | None = None,
                   pulse_scheme: PulseScheme | None = None) -> list[list[float]]:
    """F / F_max of every valve at each of `duties` (all valves at the same duty per run):
    result[k][i] is valve k at duties[i]. `pulse_scheme`: through the LLC's scheduler under
    that scheme (None: the stand's own simple PWM)."""
    stand = ValveStand(cfg)
    out: list[list[float]] = [[] for _ in range(stand.valves)]
    for i, d in enumerate(duties):
        if pulse_scheme is None:
            res = stand.run([float(d)] * stand.valves, warm=True)
        else:
            res = stand.run([float(d)] * stand.valves, warm=True, llc=True, pulse_scheme=pulse_scheme)
        for k, f in enumerate(res.force):
            out[k].append(f)
        if progress is not None:
            progress(i + 1, len(duties))
    return out
