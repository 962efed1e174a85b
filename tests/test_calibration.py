"""`robot3 calibrate valves` on the simulator's valve stand (sim_backend/valve_stand.py, calibration.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from config import load_config
from llc.control.valve_curve import ValveCurves, eq21
from sim_backend.calibration import TARGETS
from sim_backend.valve_stand import ValveStand
from tools.cli import main


def test_the_stand_gives_zero_shut_full_open_and_same_valves_same_curves() -> None:
    cfg = load_config()
    stand = ValveStand(cfg)
    assert stand.run([0.0] * 48).force == (0.0,) * 48
    full = stand.run([100.0] * 48).force
    assert min(full) > 0.99
    half = stand.run([50.0] * 48).force
    joints = cfg.robot.joints
    # two joints with the same cylinder and range have identical extensor curves (no spread)
    same = [(a, b) for a in range(len(joints)) for b in range(a + 1, len(joints))
            if joints[a].cylinder == joints[b].cylinder
            and (joints[a].min_rad, joints[a].max_rad) == (joints[b].min_rad, joints[b].max_rad)]
    assert same
    for a, b in same:
        assert half[joints[a].extensor_valve] == half[joints[b].extensor_valve]
    assert min(half) > 0.0 and max(half) < 1.0


def test_the_stand_through_the_llc_drives_what_the_quantiser_says() -> None:
    """Through the LLC's scheduler the stand's force at a whole-percent duty is its own PWM's
    (the same masks up to each joint's phase), and with dithering a fractional duty is driven
    as its average, between the forces of the two whole percents around it."""
    stand = ValveStand(load_config())
    own = stand.run([40.0] * 48)
    via = stand.run([40.0] * 48, llc=True)
    assert via.duty == (40.0,) * 48
    assert max(abs(a - b) for a, b in zip(own.force, via.force, strict=True)) < 2e-3
    up = stand.run([41.0] * 48, llc=True)
    plain = stand.run([40.3] * 48, llc=True)  # rounds to 40
    dithered = stand.run([40.3] * 48, llc=True, dither=True)
    assert plain.force == via.force
    assert all(d == pytest.approx(40.3, abs=0.011) for d in dithered.duty)  # the 100-period mean
    for k in range(48):
        lo, hi, got = via.force[k], up.force[k], dithered.force[k]
        assert lo < got < hi
        assert got == pytest.approx(lo + 0.3 * (hi - lo), abs=0.1 * (hi - lo))


def test_the_stand_refuses_a_wrong_duty_count() -> None:
    with pytest.raises(ValueError, match="47 duties for 48 valves"):
        ValveStand(load_config()).run([0.0] * 47)


def test_calibration_beats_eq21_on_spread_valves_and_the_command_writes_the_tables(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`robot3 calibrate valves` on valves 40 % apart: one run of the command (its 1 % grid),
    judged from what it prints and what it writes."""
    out, png = tmp_path / "curves.json", tmp_path / "curves.png"
    assert main(["calibrate", "valves", "--out", str(out), "--plot", str(png), "--json",
                 "--set", "sim.valve_variability=0.4"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert {"max_torque_error_pct_eq21", "max_torque_error_pct_calibrated",
            "max_torque_error_pct_calibrated_no_dither", "max_torque_error_pct_resolution_limit"} <= set(s)
    assert s["duty_dither"] is True
    # under 5 % with the LLC's duty dithering, where Eq. (21) is off by 40 % and more
    # (valves up to 40 % off, and the model is not Eq. (20))
    assert s["max_torque_error_pct_eq21"] > 40.0
    assert s["max_torque_error_pct_calibrated"] < 5.0
    assert s["median_torque_error_pct_calibrated"] < 4.0
    # without dithering the 1 % duty resolution is the floor (above 5 % at 0.3 F_max), and the
    # tables reach it
    assert s["max_torque_error_pct_calibrated_no_dither"] <= s["max_torque_error_pct_resolution_limit"] + 0.5
    assert s["max_torque_error_pct_calibrated"] < s["max_torque_error_pct_resolution_limit"]
    assert len(s["per_valve"]) == 48 and s["targets"] == list(TARGETS)
    # the file holds a measured table per valve, monotone, and not Eq. (21)
    back = ValveCurves.load(out)
    assert back.describe().count("table") == 48
    for k in (0, 17, 47):
        table = back.curve(k)
        forces = [table.force(d) for d in range(0, 101, 5)]
        assert forces == sorted(forces) and table.duty(table.force(50.0)) == pytest.approx(50.0, abs=1.0)
    assert eq21(0.5) != pytest.approx(back.curve(0).duty(0.5), abs=0.5)
    assert png.stat().st_size > 20_000


def test_off_the_simulator_the_command_needs_a_joint_with_a_load_cell(capsys: pytest.CaptureFixture[str],
                                                                      tmp_path: Path) -> None:
    assert main(["calibrate", "valves", "--out", str(tmp_path / "x.json"), "--set", "llc.hal=rig"]) == 2
    assert "needs --joint" in capsys.readouterr().err
    out = str(tmp_path / "x.json")
    assert main(["calibrate", "valves", "--out", out, "--hal", "rig", "--joint", "L2.ctf",
                 "--yes"]) == 2  # no load cell configured: the stand refuses, nothing energized
    assert "load_cell_channel is not set" in capsys.readouterr().err
