"""The posture-controlled scenarios of `robot3 sim|hlc --scenario`: stand, shove, payload,
airwalk, walk (the contract's names).

Each is an `hlc.controller.HlcController` running one behaviour (`hlc.behaviours`), plus what
the LLC must be told at every new session, in this order: GAINS for every joint (K, B from
`[hlc.joints]`), ENABLE of every joint in position + feed-forward, then one PARAM_SET of
coactivation per joint. ENABLE goes before the 24 parameter sets: those take about 0.7 s of
transaction round trips at 115200 bps, and the robot would hang limp meanwhile.

`sim_overrides` is what the scenario needs of the simulated plant — shoves, a payload, the
body suspended — which `robot3 sim` applies to the plant's config (the HLC cannot set them:
on hardware they are the world's business). Pure: no I/O, no clock.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

from config.schema import Robot3Config
from hlc.behaviours import GaitBehaviour, PushupBehaviour, StandBehaviour
from hlc.controller import Behaviour, HlcController
from llc.params import COACTIVATION_BASE
from protocol import catalog as cat
from protocol.session import HlcSession

POSTURE_SCENARIOS = ("stand", "shove", "payload", "airwalk", "walk")
FROM_REST = "sim.rest_s=2.0"  # the robot starts lying on the ground, valves vented
PAYLOAD_KG = 13.6  # 30 lb (seed Figure 10)
SHOVE_N = 60.0  # lateral shove on the body (seed Figure 8: a push by hand)
SHOVE_S = 0.2
SHOVE_EVERY_S = 4.0
SHOVE_FIRST_S = 4.0
AIRWALK_SPEED_M_S = 0.4  # the gait study's tripod speed
WALK_SPEED_M_S = 0.08


def shove_schedule(duration_s: float = 120.0) -> list[list[float]]:
    """`sim.shoves` rows: alternating +y / -y shoves every SHOVE_EVERY_S from SHOVE_FIRST_S."""
    rows, k = [], 0
    t = SHOVE_FIRST_S
    while t < duration_s:
        rows.append([t, 0.0, SHOVE_N if k % 2 == 0 else -SHOVE_N, 0.0, SHOVE_S])
        t += SHOVE_EVERY_S
        k += 1
    return rows


class PostureScenario:
    """A behaviour under posture control (see the module doc)."""

    def __init__(self, cfg: Robot3Config, name: str, behaviour: Behaviour,
                 sim_overrides: tuple[str, ...] = (), weight_n: float | None = None) -> None:
        self.name = name
        self.cfg = cfg
        self.sim_overrides = sim_overrides
        if weight_n is not None:  # the virtual model's feed-forward carries the payload too
            import dataclasses

            posture = dataclasses.replace(cfg.hlc.posture, weight_n=weight_n)
            cfg = dataclasses.replace(cfg, hlc=dataclasses.replace(cfg.hlc, posture=posture))
        self.controller = HlcController(cfg, behaviour)
        self.behaviour = behaviour
        self.joints = len(cfg.robot.joints)
        self.dt = 1.0 / cfg.llc.pwm_hz
        self._first: int | None = None
        self._last: list[Any] = []

    def on_session(self, session: HlcSession) -> None:
        g = self.cfg.hlc.joints
        with contextlib.suppress(OverflowError):  # a full queue (a long-dead link): left as it is
            session.submit(cat.Gains(txn=0, joint=cat.JOINT_ALL, stiffness=g.stiffness_n_m_rad,
                                     damping=g.damping_n_m_s, feedforward=0.0))
            session.submit(cat.Enable(txn=0, joint_mask=(1 << self.joints) - 1, mode=cat.MODE_POSITION_FF))
            for j in range(self.joints):
                session.submit(cat.ParamSet(txn=0, param_id=COACTIVATION_BASE + j, value=g.coactivation_pct))

    def time_s(self, period: int) -> float:
        if self._first is None:
            self._first = period
        return (period - self._first) * self.dt

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Any]:
        if sensor is None:
            return self._last  # latest-value state: the last commands again
        self._last = list(self.controller.step(sensor.counts, self.time_s(period), self.dt))
        return self._last

    def plan(self, period: int) -> dict[str, object]:
        """For the log: the behaviour's phase, the estimate and the virtual force."""
        last = self.controller.last
        if last is None:
            return {"phase": "waiting"}
        e = last.estimate
        out: dict[str, object] = {
            "phase": last.plan.phase, "t": last.t, "target_height": last.plan.target.height,
            "height": e.height, "x": e.x, "y": e.y, "roll_deg": math.degrees(e.roll),
            "pitch_deg": math.degrees(e.pitch), "stance": "".join("1" if s else "0" for s in last.plan.stance),
            "ik_error_max_mm": 1e3 * last.ik_error_max_m,
        }
        if last.posture is not None:
            out["fz"] = float(last.posture.force[2])
            out["cop"] = list(last.posture.cop)
        return out


def build_posture_scenario(name: str, cfg: Robot3Config) -> PostureScenario:
    """The scenario by its contract name (one of POSTURE_SCENARIOS)."""
    from hlc.posture.estimate import reference_footholds
    from kinematics.legs import LegKinematics

    ref = reference_footholds(LegKinematics(cfg.robot))
    st = cfg.hlc.stand
    if name == "stand":
        return PostureScenario(cfg, name, StandBehaviour(ref, st.height_m, st.rise_s), sim_overrides=(FROM_REST,))
    if name == "shove":
        rows = ",".join(f"[{t:g},{fx:g},{fy:g},{fz:g},{d:g}]" for t, fx, fy, fz, d in shove_schedule())
        return PostureScenario(cfg, name, StandBehaviour(ref, st.height_m, st.rise_s),
                               sim_overrides=(FROM_REST, f"sim.shoves=[{rows}]"))
    if name == "payload":
        weight = cfg.hlc.posture.weight_n + PAYLOAD_KG * 9.81
        return PostureScenario(cfg, name, PushupBehaviour(ref, st.height_m, st.rise_s),
                               sim_overrides=(FROM_REST, f"sim.payload_kg={PAYLOAD_KG}"), weight_n=weight)
    if name == "airwalk":
        return PostureScenario(cfg, name, GaitBehaviour(ref, cfg.hlc.gait, AIRWALK_SPEED_M_S, height=st.height_m,
                                                        posture=False, start_s=0.5, name="airwalk"),
                               sim_overrides=("sim.suspended=true",))
    if name == "walk":
        return PostureScenario(cfg, name, GaitBehaviour(ref, cfg.hlc.gait, WALK_SPEED_M_S, height=st.height_m,
                                                        posture=True, start_s=st.rise_s + 1.5,
                                                        rise_s=st.rise_s, name="walk"),
                               sim_overrides=(FROM_REST,))
    raise ValueError(f"unknown posture scenario {name!r}")
