"""`robot.adc.pot_margin_rad`: pots whose travel reaches beyond the joint's stops, so a joint
resting on a stop reads inside the rails (stand-up from rest needs it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from config import load_config
from llc.control.joint_law import FAULT_NONE, FAULT_RAIL_HIGH, MODE_POSITION, SpringLaw
from sim_backend.sensors import Sensors

MARGIN = 0.05
CFG = load_config()  # the packaged robot's pots reach MARGIN beyond each stop
PLAIN = load_config(None, ["robot.adc.pot_margin_rad=0"])  # pot travel = joint range


def test_the_packaged_robot_has_the_margin() -> None:
    assert CFG.robot.adc.pot_margin_rad == MARGIN


def _arm(joint: int, q: float) -> float:
    return 0.02


def test_the_simulators_pots_and_the_llcs_mapping_agree() -> None:
    sensors = Sensors.from_config(CFG)
    forces = np.zeros((6, 3))
    for jc in CFG.robot.joints[:6]:
        for q in (jc.min_rad - MARGIN / 2, jc.min_rad, (jc.min_rad + jc.max_rad) / 2, jc.max_rad):
            angles = np.array([(j.min_rad + j.max_rad) / 2 for j in CFG.robot.joints])
            angles[CFG.robot.joints.index(jc)] = q
            counts = sensors.analog(jc.pot_channel, angles, forces)
            assert jc.angle_of_counts(counts, 12, MARGIN) == pytest.approx(q, abs=1e-9)
            assert 0 < counts < 4095  # on and a little beyond its stops: inside the rails
    jc = PLAIN.robot.joints[0]
    assert jc.angle_of_counts(4095, 12, 0.0) == pytest.approx(jc.max_rad)  # margin 0: as before


@pytest.mark.parametrize("cfg, faults", [(PLAIN, True), (CFG, False)])
def test_a_joint_on_its_stop_faults_only_without_a_margin(cfg, faults) -> None:  # type: ignore[no-untyped-def]
    law = SpringLaw.from_config(cfg, _arm, cfg.sim.pneumatics.supply_pa)
    jc = cfg.robot.joints[3]
    raw = [2048] * cfg.robot.adc.channels
    lo, hi = jc.pot_span(cfg.robot.adc.pot_margin_rad)
    raw[jc.pot_channel] = round((jc.max_rad - lo) / (hi - lo) * 4095)  # resting on the upper stop
    law.publish(3, MODE_POSITION, q_set=(jc.min_rad + jc.max_rad) / 2, stiffness=10.0)
    duty = law.duty(3, 0, 0, raw)
    if faults:
        assert duty is None and law.faults[3] == FAULT_RAIL_HIGH
    else:
        assert duty is not None and law.faults[3] == FAULT_NONE
        assert law.torque[3] < 0.0  # driven back off the stop, toward the set-point


def test_beyond_a_limit_the_restoring_torque_acts_and_set_points_stay_in_the_range() -> None:
    law = SpringLaw.from_config(CFG, _arm, CFG.sim.pneumatics.supply_pa)
    jc = CFG.robot.joints[3]
    lo, hi = jc.pot_span(MARGIN)
    raw = [2048] * CFG.robot.adc.channels
    raw[jc.pot_channel] = round((jc.max_rad + MARGIN / 2 - lo) / (hi - lo) * 4095)  # past the stop
    law.publish(3, MODE_POSITION, q_set=jc.max_rad, stiffness=0.0)  # no spring: the limit alone
    assert law.duty(3, 0, 0, raw) is not None
    assert law.torque[3] == pytest.approx(-law.limit_stiffness * (law.q[3] - jc.max_rad))
    assert law.torque[3] < 0.0
    with pytest.raises(ValueError, match="q_set"):
        law.publish(3, MODE_POSITION, q_set=jc.max_rad + MARGIN / 2)  # beyond the joint's range
    assert math.isfinite(law.q[3])


class EnableWithoutSetpoints:
    """ENABLE position on a robot lying at rest, and no JOINT_SETPOINTS: the LLC holds each
    joint where it is, and some rest beyond their stops (which the pots' margin reads)."""

    name = "enable-only"

    def __init__(self, joints: int) -> None:
        self.joints = joints

    def on_session(self, session) -> None:  # type: ignore[no-untyped-def]
        from protocol import catalog as cat

        session.submit(cat.Gains(txn=0, joint=cat.JOINT_ALL, stiffness=5.0, damping=0.5, feedforward=0.0))
        session.submit(cat.Enable(txn=0, joint_mask=(1 << self.joints) - 1, mode=cat.MODE_POSITION))

    def commands(self, period, sensor):  # type: ignore[no-untyped-def]
        return []


def test_a_joint_entering_position_mode_beyond_its_stop_holds_at_the_stop() -> None:
    from timeline.lockstep import run_lockstep

    cfg = load_config(None, ["sim.rest_s=2.0"])
    result = run_lockstep(cfg, EnableWithoutSetpoints(len(cfg.robot.joints)), 0.5, consume=lambda f: None)
    beyond = [jc.name for jc, q in zip(cfg.robot.joints, result.hal.q, strict=True)  # type: ignore[attr-defined]
              if not jc.min_rad <= q <= jc.max_rad]
    assert beyond  # the case happens: some joint lies past its stop
    for jc, hold in zip(cfg.robot.joints, result.llc.node.commands.hold, strict=True):
        assert jc.min_rad <= hold <= jc.max_rad
