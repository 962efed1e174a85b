"""A joint's step response on the virtual Robot 3 under the LLC's spring law (issue 6).

The robot suspended (air-walking), every joint held by `llc.control.joint_law.SpringLaw` in
position mode at its standing angle, one joint's set-point stepped by `step_deg` after
`hold_s`: the 8 kHz scheduler, the `sim` plant and the law in lockstep on the virtual clock
(no link: the set-points are published directly, as the link thread would). The law's moment
arm is the plant's own linkage (`sim_backend.transmission`): the LLC's transmission factors
will be computed from the same geometry. Figures from the true joint angle: 10-90 % rise time,
overshoot, steady-state error (mean over the last `settle_window_s`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from config.schema import Robot3Config
from llc.clock import VirtualClock
from llc.control.joint_law import MODE_POSITION, SpringLaw
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from sim_backend.sim_hal import SimHal


@dataclass(frozen=True)
class StepResult:
    joint: str
    stiffness: float
    damping: float
    coactivation: float
    step_deg: float
    rise_time_s: float | None
    overshoot_pct: float
    steady_state_error_deg: float
    times_s: tuple[float, ...]
    angle_deg: tuple[float, ...]  # the true angle minus the pre-step set-point

    def figures(self) -> dict[str, Any]:
        return {"joint": self.joint, "stiffness": self.stiffness, "damping": self.damping,
                "coactivation": self.coactivation, "step_deg": self.step_deg,
                "rise_time_s": self.rise_time_s, "overshoot_pct": round(self.overshoot_pct, 2),
                "steady_state_error_deg": round(self.steady_state_error_deg, 3)}


def step_response(cfg: Robot3Config, joint: str = "L2.ctf", stiffness: float = 30.0,
                  damping: float = 0.0, coactivation: float = 0.0, step_deg: float = 10.0,
                  hold_s: float = 0.5, after_s: float = 1.5, settle_window_s: float = 0.3,
                  hold_stiffness: float = 30.0) -> StepResult:
    """`cfg` with the body suspended (the joint in air), whatever else it sets."""
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, suspended=True, payload_kg=0.0))
    names = [j.name for j in cfg.robot.joints]
    if joint not in names:
        raise ValueError(f"no joint {joint!r} (one of {', '.join(names)})")
    target = names.index(joint)
    hal = SimHal(cfg)
    tr = hal.pneumatics.transmissions
    qv = np.array(tr.mid_rad, dtype=float)

    def moment_arm(j: int, q: float) -> float:
        qv[j] = q
        return float(tr.geometry(qv)[1][j])

    law = SpringLaw.from_config(cfg, moment_arm, cfg.sim.pneumatics.supply_pa)
    scheduler = TickScheduler.from_config(cfg, law)
    clock = VirtualClock(cfg.llc.tick_hz)
    loop = TickLoop(scheduler, hal, clock)
    hal.open(clock)
    q0 = hal.q.copy()
    for j in range(len(names)):
        law.publish(j, MODE_POSITION, q_set=float(q0[j]), stiffness=hold_stiffness,
                    coactivation=coactivation)
    law.publish(target, MODE_POSITION, q_set=float(q0[target]), stiffness=stiffness, damping=damping,
                coactivation=coactivation)
    n = scheduler.n
    frame_s = n / cfg.llc.tick_hz
    times: list[float] = []
    angles: list[float] = []
    base = float(q0[target])
    clock.start()
    try:
        periods_hold = round(hold_s / frame_s)
        periods_after = round(after_s / frame_s)
        for p in range(periods_hold + periods_after):
            if p == periods_hold:
                law.publish(target, MODE_POSITION, q_set=base + math.radians(step_deg), stiffness=stiffness,
                            damping=damping, coactivation=coactivation)
            loop.run(n, consume=lambda rec: None)
            if p >= periods_hold:
                times.append((p - periods_hold + 1) * frame_s)
                angles.append(math.degrees(float(hal.q[target]) - base))
    finally:
        hal.close()
    return StepResult(joint, stiffness, damping, coactivation, step_deg, *_figures(times, angles, step_deg,
                                                                                settle_window_s),
                      tuple(times), tuple(angles))


def _figures(t: list[float], y: list[float], step: float,
             window: float) -> tuple[float | None, float, float]:
    """(10-90 % rise time, overshoot %, steady-state error deg), for a step of either sign."""
    r = [yi / step for yi in y]  # the response as a fraction of the step
    lo = next((ti for ti, ri in zip(t, r, strict=True) if ri >= 0.1), None)
    hi = next((ti for ti, ri in zip(t, r, strict=True) if ri >= 0.9), None)
    rise = hi - lo if lo is not None and hi is not None else None
    final = [yi for ti, yi in zip(t, y, strict=True) if ti >= t[-1] - window]
    steady = sum(final) / len(final)
    overshoot = max(0.0, (max(r) - 1.0) * 100.0)
    return rise, overshoot, step - steady
