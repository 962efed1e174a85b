"""A joint's step response on the virtual Robot 3 under the LLC's spring law.

The robot suspended (the legs in air), every joint held by `llc.control.joint_law.SpringLaw`
in position mode at its standing angle (`Hold`: a soft, well-damped hold, so the other joints
stay still), one joint's set-point stepped by `step_deg` after `hold_s`: the 8 kHz scheduler,
the `sim` plant and the law in lockstep on the virtual clock (no link: the set-points are
published directly, as the link thread would). The law's moment arm is the plant's own linkage
(`kinematics.linkage`). Valve curves: whatever the caller passes (the study measures the
plant's own per valve and pulse scheme, `scheme_curves`), else Eq. (21).

Figures, from the true joint angle relative to its angle at the step:
- rise time: 10 % -> 90 % of the final change;
- overshoot: (peak - final) / final change, % (the usual definition: against where the joint
  settles, which under P control against gravity is not quite the set-point);
- steady-state error: step - final change, deg (final: mean over the last `settle_window_s`);
- settled: the joint was still before the step and is still at the end (peak-to-peak within
  `STILL_FRACTION` of the step in both windows); a limit cycle is not a response;
- faulted: every joint the law disabled during the run (a faulted stepped joint is not
  settled; the study's JSON shows the others, which should be none);
- damping ratio: from the overshoot of a second-order system, zeta = -ln(OS) / sqrt(pi^2 +
  ln^2(OS)) (1.0 for no overshoot; None when not settled). zeta >= 0.5 <=> OS <= 16.3 %.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from config.schema import PulseScheme, Robot3Config
from llc.clock import VirtualClock
from llc.control.filters import DEFAULT_POLE_RAD_S, DEFAULT_ZERO_RAD_S, LeadCompensator
from llc.control.joint_law import MODE_POSITION, SpringLaw
from llc.control.valve_curve import ValveCurves
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from sim_backend.sim_hal import SimHal

STILL_FRACTION = 0.1  # peak-to-peak (of the step) that still counts as still
SEED_LEAD = (DEFAULT_ZERO_RAD_S, DEFAULT_POLE_RAD_S)  # the seed's (1/35 s + 1)/(1/85 s + 1)


@dataclass(frozen=True)
class Hold:
    """How every other joint is held during the step: soft and coactivated, so it stays put."""

    stiffness: float = 5.0  # N m / rad
    damping: float = 0.2  # N m s / rad
    coactivation: float = 40.0  # % on both sides


@dataclass(frozen=True)
class StepSetup:
    """The stepped joint's law: torque = K error - B qdot, lead on the error if given."""

    joint: str = "L2.ctf"
    stiffness: float = 10.0
    damping: float = 0.0
    coactivation: float = 0.0
    lead: tuple[float, float] | None = None  # (zero, pole) rad/s of the lead compensator
    pulse_scheme: PulseScheme = "simple"
    step_deg: float = 10.0


@dataclass(frozen=True)
class StepResult:
    setup: StepSetup
    rise_time_s: float | None
    overshoot_pct: float
    steady_state_error_deg: float
    settled: bool
    damping_ratio: float | None
    times_s: tuple[float, ...]
    angle_deg: tuple[float, ...]  # the true angle minus its value at the step
    faulted: tuple[str, ...] = ()  # joints the law disabled on a sensor fault during the run

    def figures(self) -> dict[str, Any]:
        s = self.setup
        return {"joint": s.joint, "pulse_scheme": s.pulse_scheme, "stiffness": s.stiffness,
                "damping": s.damping, "coactivation": s.coactivation,
                "lead": list(s.lead) if s.lead else None, "step_deg": s.step_deg,
                "rise_time_s": self.rise_time_s, "overshoot_pct": round(self.overshoot_pct, 2),
                "steady_state_error_deg": round(self.steady_state_error_deg, 3),
                "settled": self.settled, "faulted_joints": list(self.faulted),
                "damping_ratio": None if self.damping_ratio is None else round(self.damping_ratio, 3)}


def damping_ratio(overshoot_pct: float) -> float:
    """The damping ratio of the second-order system with this overshoot (1.0 for none)."""
    if overshoot_pct <= 0.0:
        return 1.0
    ln = math.log(overshoot_pct / 100.0)
    return -ln / math.sqrt(math.pi ** 2 + ln * ln)


def step_response(cfg: Robot3Config, setup: StepSetup | None = None, curves: ValveCurves | None = None,
                  hold: Hold | None = None, hold_s: float = 1.0, after_s: float = 1.5,
                  settle_window_s: float = 0.4) -> StepResult:
    """`cfg` with the body suspended (the joint in air) and `setup`'s pulse scheme."""
    setup = setup if setup is not None else StepSetup()
    hold = hold if hold is not None else Hold()
    cfg = dataclasses.replace(
        cfg, sim=dataclasses.replace(cfg.sim, suspended=True, payload_kg=0.0),
        llc=dataclasses.replace(cfg.llc, pulse_scheme=setup.pulse_scheme))
    names = [j.name for j in cfg.robot.joints]
    if setup.joint not in names:
        raise ValueError(f"no joint {setup.joint!r} (one of {', '.join(names)})")
    target = names.index(setup.joint)
    hal = SimHal(cfg)
    law = SpringLaw.from_config(cfg, hal.pneumatics.transmissions.moment_arm_at,
                                cfg.sim.pneumatics.supply_pa, curves)
    if setup.lead is not None:
        lead = LeadCompensator(cfg.llc.pwm_hz, len(names))
        lead.configure(target, *setup.lead)
        lead.enable(target, True)
        law.error_filter = lead.step
    scheduler = TickScheduler.from_config(cfg, law)
    clock = VirtualClock(cfg.llc.tick_hz)
    loop = TickLoop(scheduler, hal, clock)
    hal.open(clock)
    q0 = hal.q.copy()

    def command(q_set: float) -> None:
        law.publish(target, MODE_POSITION, q_set=q_set, stiffness=setup.stiffness,
                    damping=setup.damping, coactivation=setup.coactivation)

    for j in range(len(names)):
        law.publish(j, MODE_POSITION, q_set=float(q0[j]), stiffness=hold.stiffness,
                    damping=hold.damping, coactivation=hold.coactivation)
    base = float(q0[target])
    command(base)
    n = scheduler.n
    frame_s = n / cfg.llc.tick_hz
    periods_hold, periods_after = round(hold_s / frame_s), round(after_s / frame_s)
    before: list[float] = []
    angles: list[float] = []
    clock.start()
    try:
        for p in range(periods_hold + periods_after):
            if p == periods_hold:
                command(base + math.radians(setup.step_deg))
            loop.run(n, consume=lambda rec: None)
            (angles if p >= periods_hold else before).append(math.degrees(float(hal.q[target])))
    finally:
        hal.close()
    window = max(1, round(settle_window_s / frame_s))
    at_step = sum(before[-window:]) / window  # the held angle (a single sample carries ripple)
    y = [a - at_step for a in angles]
    t = [(k + 1) * frame_s for k in range(len(y))]
    rise, overshoot, error = _figures(t, y, setup.step_deg, window)
    still = STILL_FRACTION * abs(setup.step_deg)
    settled = (max(before[-window:]) - min(before[-window:]) <= still
               and max(y[-window:]) - min(y[-window:]) <= still
               and abs(setup.step_deg - error) >= 0.2 * abs(setup.step_deg))  # it moved
    faulted = tuple(name for name, code in zip(names, law.fault_counts, strict=True) if code)
    settled = settled and setup.joint not in faulted  # a disabled joint is not a response
    zeta = damping_ratio(overshoot) if settled else None
    return StepResult(setup, rise, overshoot, error, settled, zeta, tuple(t), tuple(y), faulted)


def _figures(t: Sequence[float], y: Sequence[float], step: float,
             window: int) -> tuple[float | None, float, float]:
    """(10-90 % rise time of the final change, overshoot % of it, step - final change)."""
    final = sum(y[-window:]) / window
    if final * step <= 0.0:  # went the wrong way or nowhere
        return None, 0.0, step - final
    r = [yi / final for yi in y]
    lo = next((ti for ti, ri in zip(t, r, strict=True) if ri >= 0.1), None)
    hi = next((ti for ti, ri in zip(t, r, strict=True) if ri >= 0.9), None)
    rise = hi - lo if lo is not None and hi is not None else None
    return rise, max(0.0, (max(r) - 1.0) * 100.0), step - final


def reachable_stiffness(cfg: Robot3Config, setup: StepSetup, stiffnesses: Sequence[float],
                        curves: ValveCurves | None = None, zeta: float = 0.5,
                        hold: Hold | None = None, refine: int = 3) -> tuple[float | None, list[StepResult]]:
    """The highest stiffness at which the response settles with damping ratio >= `zeta`, and
    every response run. The ascending `stiffnesses` are tried until one fails after one has
    passed (failures before the first pass are responses too slow to settle in the window);
    the bracket [last pass, first fail] is then bisected `refine` times (geometrically). None
    if none passes."""
    best: float | None = None
    fail: float | None = None
    runs: list[StepResult] = []

    def passes(k: float) -> bool:
        res = step_response(cfg, dataclasses.replace(setup, stiffness=float(k)), curves, hold)
        runs.append(res)
        return res.damping_ratio is not None and res.damping_ratio >= zeta

    for k in sorted(stiffnesses):
        if passes(k):
            best = float(k)
        elif best is not None:
            fail = float(k)
            break
    if best is not None and fail is not None:
        for _ in range(refine):
            mid = math.sqrt(best * fail)
            if passes(mid):
                best = mid
            else:
                fail = mid
    return best, runs
