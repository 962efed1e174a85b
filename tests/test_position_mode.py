"""Position mode end to end (issue 6): the HLC's ENABLE, GAINS and JOINT_SETPOINTS over the
emulated link drive a joint of the virtual Robot 3 through the LLC's spring law."""

from __future__ import annotations

import json
import math
from pathlib import Path

from config import load_config
from config.schema import Robot3Config
from hlc.scenarios import Command
from mcaplog.reader import iter_run
from protocol import catalog as cat
from protocol.session import HlcSession
from tools.sim_lockstep import run_lockstep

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
        assert result.llc.modes[k] == cat.MODE_POSITION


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
    assert result.llc._status(80).faults & cat.FAULT_SENSOR_RANGE  # reaches the HLC in LLC_STATUS
    events = [json.loads(m.data) for m in iter_run(tmp_path / "run", topics=["/llc/events"])]
    errors = [e["message"] for e in events if e["level"] >= 4]
    assert any("L2.ctf disabled: pot at full scale" in e for e in errors)
