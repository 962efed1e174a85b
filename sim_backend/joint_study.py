"""`robot3 study joint-step`: the spring law's step response and reachable stiffness.

One middle-leg joint in air (`sim_backend.step_response`), 10 deg step, for five laws:

    p              torque = K error (simple PWM)
    p_coact        ... with coactivation on both sides
    p_lead         ... with the lead compensator on the error (the seed's 35/85 rad/s)
    p_coact_lead   both
    p_predicted    P alone under predicted PWM

For each, the stiffness reachable at damping ratio >= 0.5 (`reachable_stiffness`: sweep,
then bisect the bracket), the step figures there, and the figures of all five at one common
stiffness (P's reachable one), so rise time, overshoot and error compare like for like.
Ratios: lead vs none (with and without coactivation) — Figure 41's claim —, and predicted vs
simple PWM (section 6.2's).

Study conditions, each a deliberate choice the JSON reports:
- Valve curves: the plant's own, measured per pulse scheme on the valve stand
  (`sim_backend.valve_stand`), as a user would after `robot3 calibrate valves`. Eq. (21) is the
  seed's 50 Hz curve; at 80 Hz the plant's valves give no force below ~32 % (the 4 ms open
  delay is 32 % of a 12.5 ms period) where Eq. (21) expects force from 23.6 %, so a law on
  Eq. (21) alone asks for up to ten times the force it gets at low effort.
- Passive joint damping in the plant, `passive_damping` N m s/rad (default 0.3): the seed's
  Figure 40 system has a passive mass/damper with a 5 Hz cutoff (b/m = 31 /s); the middle
  femur's inertia is about 0.01 kg m^2, so b = 0.3. The plant's default is no viscous damping
  at all (`sim.pneumatics.damping_n_m_s = 0`), and with none every law here limit-cycles
  before K = 2 — the "ringing" the seed describes, with nothing to tame it.
- Coactivation `coactivation` % (default 35): the seed used 20-30 % at 50 Hz, just above its
  valves' zero-force duty (23 %); 35 % is the same place on this plant's 80 Hz curve (~32 %).
  At 25 % the passive side would produce no pressure, hence no damping.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

from config.schema import PulseScheme, Robot3Config
from llc.control.valve_curve import ValveCurves
from sim_backend.calibration import tables_from
from sim_backend.step_response import (
    SEED_LEAD,
    StepResult,
    StepSetup,
    reachable_stiffness,
    step_response,
)
from sim_backend.valve_stand import measure_curves

STIFFNESS_GRID = (2.0, 3.0, 4.0, 6.0, 8.0, 11.0, 16.0, 22.0, 32.0, 45.0, 64.0, 90.0)  # N m / rad
CURVE_GRID = tuple(range(0, 101, 2))
LAWS = ("p", "p_coact", "p_lead", "p_coact_lead", "p_predicted")


def scheme_curves(cfg: Robot3Config, scheme: PulseScheme, grid: Sequence[int] = CURVE_GRID) -> ValveCurves:
    """Every valve's table measured on the stand, driven by the LLC's scheduler under `scheme`."""
    return tables_from(grid, measure_curves(cfg, grid, pulse_scheme=scheme))


def joint_step_study(cfg: Robot3Config, joint: str = "L2.ctf", step_deg: float = 10.0,
                     passive_damping: float = 0.3, coactivation: float = 35.0,
                     lead: tuple[float, float] = SEED_LEAD,
                     stiffnesses: Sequence[float] = STIFFNESS_GRID, refine: int = 3,
                     progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(
        cfg.sim, pneumatics=dataclasses.replace(cfg.sim.pneumatics, damping_n_m_s=passive_damping)))
    steps = len(LAWS) + 2
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, steps)

    curves = {"simple": scheme_curves(cfg, "simple")}
    tick()
    curves["predicted"] = scheme_curves(cfg, "predicted")
    tick()
    base = StepSetup(joint=joint, step_deg=step_deg)
    setups = {
        "p": base,
        "p_coact": dataclasses.replace(base, coactivation=coactivation),
        "p_lead": dataclasses.replace(base, lead=lead),
        "p_coact_lead": dataclasses.replace(base, coactivation=coactivation, lead=lead),
        "p_predicted": dataclasses.replace(base, pulse_scheme="predicted"),
    }
    reachable: dict[str, float | None] = {}
    at_reachable: dict[str, dict[str, Any] | None] = {}
    sweeps: dict[str, list[dict[str, Any]]] = {}
    traces: dict[str, StepResult] = {}
    for name, setup in setups.items():
        k, runs = reachable_stiffness(cfg, setup, stiffnesses, curves[setup.pulse_scheme], refine=refine)
        reachable[name] = None if k is None else round(k, 2)
        sweeps[name] = [r.figures() for r in runs]
        best = next((r for r in runs if k is not None and r.setup.stiffness == k), None)
        at_reachable[name] = None if best is None else best.figures()
        if best is not None:
            traces[name] = best
        tick()
    common = reachable["p"] if reachable["p"] is not None else stiffnesses[0]
    at_common = {name: step_response(cfg, dataclasses.replace(setup, stiffness=common),
                                     curves[setup.pulse_scheme]) for name, setup in setups.items()}

    def ratio(a: str, b: str) -> float | None:
        x, y = reachable[a], reachable[b]
        return None if x is None or y is None else round(x / y, 3)

    return {
        "joint": joint, "step_deg": step_deg, "pwm_hz": cfg.llc.pwm_hz, "zeta": 0.5,
        "passive_damping": passive_damping, "coactivation": coactivation, "lead": list(lead),
        "valve_curves": "measured on the stand per pulse scheme",
        "reachable_stiffness": reachable,
        "lead_stiffness_ratio": ratio("p_lead", "p"),
        "lead_stiffness_ratio_coactivated": ratio("p_coact_lead", "p_coact"),
        "predicted_vs_simple_stiffness_ratio": ratio("p_predicted", "p"),
        "at_reachable": at_reachable,
        "common_stiffness": common,
        "at_common_stiffness": {name: r.figures() for name, r in at_common.items()},
        "sweeps": sweeps,
        "traces": {name: {"t_s": list(r.times_s), "angle_deg": [round(a, 3) for a in r.angle_deg]}
                   for name, r in {**{f"{n}@reachable": t for n, t in traces.items()},
                                   **{f"{n}@common": r for n, r in at_common.items()}}.items()},
    }
