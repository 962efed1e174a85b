"""A lockstep run of scenario `teleop`, driven by a scripted TeleopInput at given periods and
logged: its /hlc/cmd_vel records; `robot3 replay --into hlc` of it without a difference (the
replay feeds the commands the records say were taken back in at their periods), and with a
difference once those records are gone (the sensor stream alone does not say what a person asked
for); and its judge's figures, on the plant's truth (hlc/steer_figures.py, TeleopJudge)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from config import load_config
from hlc.command import VelocityCommand
from hlc.judges import judge_for
from hlc.posture_scenarios import TeleopScenario, build_posture_scenario, scenario_overrides
from hlc.steer_figures import YAW_RATE_TOLERANCE, TeleopJudge
from mcaplog import topics as T
from mcaplog.reader import iter_run, scan_file
from mcaplog.writer import RunLogWriter
from timeline.lockstep import run_lockstep
from tools.cli import main

# One worker for the module: its tests share one 10.5 s run (the module fixture), which each
# pytest-xdist worker would otherwise simulate again (6.5 s of the suite's CPU)
pytestmark = pytest.mark.xdist_group("teleop_replay")

DURATION_S = 10.5  # a turn long enough to measure (2 s steady), and as long still after it
TURN = VelocityCommand(0.0, 0.0, 0.15)
ARC = VelocityCommand(0.04, 0.0, 0.1)


def _script(period: int) -> VelocityCommand | None:
    """What the scripted driver sends after `period` (10 Hz): a turn, then an arc, then nothing."""
    if period % 8:
        return None
    if 248 <= period < 520:
        return TURN
    if 520 <= period < 560:
        return ARC
    return None  # quiet from 7 s: the limiter's timeout stops the robot (its ramp down: 0.8 s)


@dataclass
class TeleopRun:
    log: Path
    judge: TeleopJudge


@pytest.fixture(scope="module")
def teleop(tmp_path_factory: pytest.TempPathFactory) -> TeleopRun:
    log = tmp_path_factory.mktemp("teleop") / "run"
    cfg = load_config(None, list(scenario_overrides("teleop")))
    scenario = build_posture_scenario("teleop", cfg)
    assert isinstance(scenario, TeleopScenario)
    judge = judge_for(scenario)
    assert isinstance(judge, TeleopJudge)

    def drive(period: int, hal: Any) -> None:  # after the period's HLC step: taken at the next one
        judge.observe(period, hal)
        command = _script(period)
        if command is not None:
            scenario.teleop.offer(command, period / cfg.llc.pwm_hz, "live")

    run_lockstep(cfg, scenario, DURATION_S, consume=lambda frame: None, observe=drive, log_dir=log)
    return TeleopRun(log, judge)


@pytest.fixture
def teleop_run(teleop: TeleopRun) -> Path:
    return teleop.log


def _cmd_vel(run: Path) -> list[dict[str, Any]]:
    topic = T.BY_NAME["/hlc/cmd_vel"]
    return [T.decode(topic, m.data) for m in iter_run(run) if m.topic == "/hlc/cmd_vel"]


def _replay(run: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, Any]]:
    capsys.readouterr()
    code = main(["replay", str(run), "--into", "hlc", "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1])


def test_the_run_logs_what_was_taken_and_what_the_gait_followed(teleop_run: Path) -> None:
    records = _cmd_vel(teleop_run)
    assert len(records) >= DURATION_S * 80 - 10  # one a period
    taken = [r for r in records if r["taken"]]
    sent = sum(_script(p) is not None for p in range(round(DURATION_S * 80)))
    assert len(taken) == sent and {r["source"] for r in taken} == {"live"}
    assert [r["seq"] for r in taken] == list(range(1, sent + 1))
    assert {(r["vx"], r["vy"], r["yaw_rate"]) for r in taken} == {(0.0, 0.0, 0.15), (0.04, 0.0, 0.1)}
    assert max(r["output_yaw_rate"] for r in records) == pytest.approx(0.15)
    last = records[-1]  # quiet for 3.5 s: timed out, ramped to a stop
    assert last["timed_out"] and last["command_timeouts"] == 1
    assert (last["output_vx"], last["output_vy"], last["output_yaw_rate"]) == (0.0, 0.0, 0.0)


def test_hlc_replay_of_a_teleop_run_has_no_difference(teleop_run: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    code, r = _replay(teleop_run, capsys)
    assert r["scenario"] == "teleop" and r["steps_compared"] == r["steps_recorded"] >= 470
    assert r["frames_compared"] > 470
    assert r["differences"] == 0 and r["header_differences"] == 0, r["first_differences"]
    assert code == 0


def test_without_its_commands_the_replay_differs(teleop_run: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    scan, messages = scan_file(teleop_run / "hlc.mcap")
    with RunLogWriter(tmp_path, "hlc", metadata=scan.metadata) as writer:  # type: ignore[arg-type]
        for m in messages:
            if m.topic != "/hlc/cmd_vel":
                writer.write(m.topic, m.log_time_ns, m.data, m.publish_time_ns)
    code, r = _replay(tmp_path, capsys)
    assert code == 1 and r["differences"] > 0
    first = min(d["period"] for d in r["first_differences"])
    assert first >= 248  # the same until the first command would have been taken


def test_the_judge_measures_the_turn_the_command_asked_for(teleop: TeleopRun) -> None:
    f = teleop.judge.figures()
    assert f["fell"] is False and f["success"] is True and f["reached"] is True
    turning = [s for s in f["steady"] if s["commanded_yaw_rate_rad_s"] == TURN.yaw_rate]
    [turn] = turning  # the turn's stretch: 0.15 rad/s, held long enough to measure
    assert abs(turn["measured_yaw_rate_rad_s"] / TURN.yaw_rate - 1.0) <= YAW_RATE_TOLERANCE
    assert f["turned_deg"] > 10.0  # left: positive
    [still] = [s for s in f["steady"] if s["commanded_yaw_rate_rad_s"] == 0.0 and s["start_s"] > 5.0]
    assert abs(still["measured_yaw_rate_rad_s"]) <= f["target_still_rad_s"]  # stopped after the timeout
    assert f["command_timeouts"] == 1 and f["commands_taken"] == sum(
        _script(p) is not None for p in range(round(DURATION_S * 80)))
    assert 0.5 <= f["timeout_after_last_s"] <= 0.5 + 1.5 / 80  # the 0.5 s rule, to the period


def test_a_robot_turning_the_other_way_is_no_success(teleop: TeleopRun) -> None:
    judge = teleop.judge
    rows = judge.rows.array()
    saved = rows[:, 6].copy()
    try:
        rows[:, 6] = -saved  # the truth's yaw mirrored: it turned right when asked to turn left
        f = judge.figures()
    finally:
        rows[:, 6] = saved
    assert f["fell"] is False and f["success"] is False and f["turned_deg"] < -10.0
    assert f["yaw_rate_ratio_min"] < 0.0
