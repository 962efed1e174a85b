"""The posture controller's feed-forward in the LLC: FOOT_FORCES -> tau = -J^T F from
the background work -> the spring law's torque in position + feed-forward mode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from config import load_config
from config.schema import Robot3Config
from hlc.scenarios import Command
from llc.control.commanded import CommandedLaw
from llc.control.joint_law import MODE_POSITION, MODE_POSITION_FF
from protocol import catalog as cat
from protocol.session import HlcSession
from timeline.lockstep import run_lockstep

CFG = load_config(None, ["sim.suspended=true"])
N = len(CFG.robot.joints)


def _mid_raw(cfg: Robot3Config) -> list[int]:
    raw = [2048] * cfg.robot.adc.channels
    for k, j in enumerate(cfg.robot.joints):
        raw[j.pot_channel] = 1500 + 40 * k  # away from mid-range and from every limit
    return raw


def _law_with_forces(forces: list[float]) -> tuple[CommandedLaw, list[int]]:
    law = CommandedLaw.from_config(CFG)
    raw = _mid_raw(CFG)
    law.set_foot_forces(forces)
    law.step_background(raw)
    q = CFG.robot.joint_angles(raw)
    law.publish_position([MODE_POSITION_FF] * N, q, [(0.0, 0.0, 0.0)] * N)  # no spring: ff only
    return law, raw


def test_the_law_applies_minus_j_transpose_f_in_position_ff_mode_only() -> None:
    forces = [0.0, 0.0, 0.0] * 6
    forces[6:9] = [5.0, -3.0, 40.0]  # leg L2 pushes: ground reaction up, a little back and in
    law, raw = _law_with_forces(forces)
    bg = law.background
    assert bg is not None
    table = bg.published
    leg = bg.legs.index("L2")
    for j in range(N):
        law.duty(j, 0, 0, raw)
    l2 = [k for k, jc in enumerate(CFG.robot.joints) if jc.leg == "L2"]
    jac = np.array(table.jacobians[leg])
    expected = -(jac.T @ np.array([5.0, -3.0, 40.0]))
    got = [law.spring.torque[k] for k in l2]
    assert got == pytest.approx(expected.tolist(), rel=1e-9, abs=1e-12)
    assert any(abs(t) > 0.5 for t in got)  # a real torque, not zeros
    others = [law.spring.torque[k] for k in range(N) if k not in l2]
    assert others == pytest.approx([0.0] * len(others), abs=1e-12)  # legs with no force

    q = CFG.robot.joint_angles(raw)
    law.publish_position([MODE_POSITION] * N, q, [(0.0, 0.0, 0.0)] * N)
    for j in range(N):
        law.duty(j, 0, 1, raw)
    assert [law.spring.torque[k] for k in l2] == pytest.approx([0.0] * len(l2), abs=1e-12)


def test_bad_foot_forces_are_refused_whole_and_the_previous_ones_stay() -> None:
    good = [0.0, 0.0, 20.0] * 6
    law, raw = _law_with_forces(good)
    for bad in (math.nan, math.inf, 1e6):
        forces = list(good)
        forces[7] = bad
        with pytest.raises(ValueError, match=r"L2"):
            law.set_foot_forces(forces)
    assert law.background is not None and law.background.foot_forces == tuple(good)
    law.publish_safe()  # safe state: no feed-forward survives it
    law.step_background(raw)
    assert law.background.published.tau_ff == (0.0,) * N


class ForcesOnL2:
    """Joint L2.ctf in position + feed-forward at mid-range with a soft spring; FOOT_FORCES
    push the L2 foot with `fz` N every period (the other feet 0)."""

    name = "forces-on-l2"

    def __init__(self, cfg: Robot3Config, fz: float) -> None:
        self.cfg = cfg
        self.joint = [j.name for j in cfg.robot.joints].index("L2.ctf")
        self.fz = fz

    def on_session(self, session: HlcSession) -> None:
        session.submit(cat.Gains(txn=0, joint=self.joint, stiffness=5.0, damping=0.2, feedforward=0.0))
        session.submit(cat.Enable(txn=0, joint_mask=1 << self.joint, mode=cat.MODE_POSITION_FF))

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        forces = [0.0] * 18
        forces[8] = self.fz
        mid = [round(4095 * 0.5)] * N
        return [cat.FootForces(force=tuple(forces)), cat.JointSetpoints(position=tuple(mid))]


def test_foot_forces_over_the_link_move_the_joint_the_way_minus_j_transpose_f_says() -> None:
    k = [j.name for j in CFG.robot.joints].index("L2.ctf")
    angles = {}
    for fz in (0.0, 30.0):
        # 3 s: settled (the plant's passive damping slows the joint)
        result = run_lockstep(CFG, ForcesOnL2(CFG, fz), 3.0, consume=lambda f: None)
        assert result.llc.node.foot_force_updates >= 1 and result.llc.node.foot_forces_refused == 0
        angles[fz] = float(result.hal.q[k])  # type: ignore[attr-defined]
    # an upward ground reaction on the foot asks the leg to push down: -J^T F on the femur
    # joint is negative (femur down, kinematics sign convention), so the joint ends lower
    assert angles[30.0] < angles[0.0] - math.radians(2.0)
