"""Position mode end to end: the HLC's ENABLE, GAINS and JOINT_SETPOINTS over the
emulated link drive a joint of the virtual Robot 3 through the LLC's spring law."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from config import load_config
from config.schema import Robot3Config
from hlc.scenarios import Command
from mcaplog.reader import iter_run
from protocol import catalog as cat
from protocol.session import HlcSession
from timeline.lockstep import run_lockstep

CFG = load_config(None, ["sim.suspended=true"])


class PositionStep:
    """Joint `joint` in position mode, its set-point `step_deg` above mid-range from the
    first period on; every other joint disabled."""

    name = "position-step"

    def __init__(self, cfg: Robot3Config, joint: str, target_rad: float, stiffness: float) -> None:
        self.cfg = cfg
        self.joint = [j.name for j in cfg.robot.joints].index(joint)
        self.target = target_rad
        self.stiffness = stiffness

    def on_session(self, session: HlcSession) -> None:
        session.submit(cat.Gains(txn=0, joint=self.joint, stiffness=self.stiffness, damping=0.0,
                                 feedforward=0.0))
        session.submit(cat.Enable(txn=0, joint_mask=1 << self.joint, mode=cat.MODE_POSITION))

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        positions = []
        for k, j in enumerate(self.cfg.robot.joints):
            q = self.target if k == self.joint else (j.min_rad + j.max_rad) / 2
            positions.append(round((q - j.min_rad) / (j.max_rad - j.min_rad) * 4095))
        return [cat.JointSetpoints(position=tuple(positions))]


def test_a_joint_follows_its_set_point_through_the_link_and_the_spring_law() -> None:
    joint = "L2.ctf"
    k = [j.name for j in CFG.robot.joints].index(joint)
    jc = CFG.robot.joints[k]
    start = None

    for target_deg in (50.0, 70.0):
        target = math.radians(target_deg)
        result = run_lockstep(CFG, PositionStep(CFG, joint, target, 30.0), 1.5, consume=lambda f: None)
        assert result.hlc.session.counters.txn_ok >= 2  # GAINS and ENABLE acknowledged
        q = float(result.hal.q[k])  # type: ignore[attr-defined]
        start = start if start is not None else q
        assert jc.min_rad < q < jc.max_rad
        assert abs(q - target) < math.radians(12.0), (target_deg, math.degrees(q))
        assert result.llc.node.modes[k] == cat.MODE_POSITION


def test_a_saturated_pot_disables_its_joint_reports_it_and_logs_why(tmp_path: Path) -> None:
    k = [j.name for j in CFG.robot.joints].index("L2.ctf")
    channel = CFG.robot.joints[k].pot_channel
    fault = f'{{ channel = {channel}, kind = "saturate_high", time_s = 0.6 }}'
    cfg = load_config(None, ["sim.suspended=true", f"sim.sensors.faults=[{fault}]"])
    result = run_lockstep(cfg, PositionStep(cfg, "L2.ctf", math.radians(50.0), 30.0), 1.2,
                          consume=lambda f: None, log_dir=tmp_path / "run")
    law = result.llc.law
    assert law.spring.faults[k] != 0  # latched
    assert law.duty(k, 0, 0, [0] * 42) is None  # no valve driven on a bad reading
    assert result.llc.node._status_message(80).faults & cat.FAULT_SENSOR_RANGE  # in LLC_STATUS to the HLC
    assert result.hlc.node.llc_faults & cat.FAULT_SENSOR_RANGE  # ... and the HLC has it
    assert "sensor reading out of range" in result.hlc.summary()["llc_faults_seen"]
    events = [json.loads(m.data) for m in iter_run(tmp_path / "run", topics=["/llc/events"])]
    errors = [e["message"] for e in events if e["level"] >= 4]
    assert any("L2.ctf disabled: pot at full scale" in e for e in errors)
    hlc_events = [json.loads(m.data) for m in iter_run(tmp_path / "run", topics=["/hlc/events"])]
    assert any("LLC reports: sensor reading out of range" in e["message"] for e in hlc_events
               if e["level"] >= 4)


def test_the_lead_compensator_shapes_the_position_error_only_when_enabled() -> None:
    from llc.control.commanded import CommandedLaw

    def torques(lead_on: bool) -> list[float]:
        law = CommandedLaw.from_config(CFG)
        assert law.lead is not None
        law.lead.enable(3, lead_on)
        raw = [2048] * 42
        law.publish_position([cat.MODE_POSITION if j == 3 else cat.MODE_DISABLED for j in range(24)],
                             [0.0] * 24, [(10.0, 0.0, 0.0)] * 24)
        out = []
        for period, counts in enumerate((2048, 2048, 2200, 2200, 2200)):  # the joint moves once
            raw[CFG.robot.joints[3].pot_channel] = counts
            law.duty(3, period * 100, period, raw)
            out.append(law.spring.torque[3])
        return out

    plain, lead = torques(False), torques(True)
    assert plain[:2] == lead[:2]  # a steady error: the lead's DC gain is 1
    assert abs(lead[2] - lead[1]) > abs(plain[2] - plain[1]) * 1.5  # the change is amplified (p/z)
    assert lead[-1] == pytest.approx(plain[-1], rel=0.05)  # and settles back to it
