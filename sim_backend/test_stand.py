"""The valve test stand on the simulator: every joint held still, each valve's steady force.

`robot3 calibrate valves` on the simulator (seed section 4.2: a valve curve per valve,
measured with the joint held still). The robot's own 48 valves and chambers
(`sim_backend.pneumatics`, with its valve-to-valve spread when `sim.valve_variability` > 0)
with every joint clamped at mid-range (q fixed, q̇ = 0: a rigid fixture), each valve driven by
simple PWM at `llc.pwm_hz` with its own duty (energized for the first round(duty) percent of
each period), the other chamber of its joint vented. The steady normalised force of a valve is
its chamber's mean gauge pressure over a block of whole periods once two successive blocks
agree for every valve (the big rear chambers of slow valves take over a second), over
supply: at a fixed
joint angle force = p A, so p / p_supply is F / F_max, the seed's normalisation.

All 48 chambers are measured in one run: with the supply network off (the default) chambers do
not interact, so this equals 48 separate runs; with `sim.pneumatics` cross-talk on, the
valves' mutual draw is part of what is measured, as on a real manifold.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from config.schema import Robot3Config
from sim_backend.pneumatics import Pneumatics

BLOCK_PERIODS = 4  # the steady force is a mean over this many whole periods
SETTLED = 1e-3  # ... once two successive blocks agree within this (F / F_max) for every valve
MAX_PERIODS = 160  # 2 s at 80 Hz: the big rear chambers of slow valves take over a second


@dataclass(frozen=True)
class StandResult:
    force: tuple[float, ...]  # F / F_max per valve, steady state
    duty: tuple[int, ...]  # the whole-percent duty each valve ran at


class ValveTestStand:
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
        self.supply = cfg.sim.pneumatics.supply_pa
        self.periods_run = 0  # of the last run (until steady)

    def run(self, duties: Sequence[float]) -> StandResult:
        """Every valve at its own duty (%) until steady; the normalised force of each."""
        if len(duties) != self.valves:
            raise ValueError(f"{len(duties)} duties for {self.valves} valves")
        n = self.n
        ticks = [round(min(100.0, max(0.0, d)) * n / 100.0) for d in duties]  # energized ticks
        masks = [0] * n  # the mask at each tick of the period
        for k, on in enumerate(ticks):
            for t in range(on):
                masks[t] |= 1 << k
        pn = Pneumatics.from_config(self.cfg)
        pn.reset(self.q)
        block = BLOCK_PERIODS * n
        acc = np.zeros(2 * len(self.q))
        previous: np.ndarray | None = None
        mean = acc
        samples = 0
        last = -1
        for tick in range(MAX_PERIODS * n):
            mask = masks[tick % n]
            if mask != last:
                pn.set_valves(tick, mask)
                last = mask
            if (tick + 1) % self.step == 0:
                pn.advance(tick + 1, self.q, self.qd)
                acc += pn.chamber_pressures_pa()
                samples += 1
            if (tick + 1) % block == 0:  # a block of whole periods: steady yet?
                mean = acc / samples / self.supply
                if previous is not None and float(np.max(np.abs(mean - previous))) < SETTLED:
                    break
                previous, acc, samples = mean, np.zeros_like(acc), 0
        self.periods_run = (tick + 1) // n
        force = tuple(float(min(1.0, max(0.0, mean[c]))) for c in self.chamber)
        return StandResult(force, tuple(round(t * 100 / n) for t in ticks))


def measure_curves(cfg: Robot3Config, duties: Sequence[int],
                   progress: Callable[[int, int], None] | None = None) -> list[list[float]]:
    """F / F_max of every valve at each of `duties` (all valves at the same duty per run):
    result[k][i] is valve k at duties[i]."""
    stand = ValveTestStand(cfg)
    out: list[list[float]] = [[] for _ in range(stand.valves)]
    for i, d in enumerate(duties):
        res = stand.run([float(d)] * stand.valves)
        for k, f in enumerate(res.force):
            out[k].append(f)
        if progress is not None:
            progress(i + 1, len(duties))
    return out
