"""The `sim` HAL backend: the virtual Robot 3 (mechanics + pneumatics + sensors) in lockstep."""

from __future__ import annotations

import json

import pytest

from config import load_config
from hal import create_hal
from llc.clock import VirtualClock
from sim_backend.sim_hal import SimHal
from tools.cli import main

SUSPENDED = ["llc.hal=sim", "sim.suspended=true"]


def drive(hal: SimHal, ticks: int, mask: int, channel: int) -> list[int]:
    """Write `mask` every tick and read `channel` every 8th tick; the counts read."""
    out = [0] * hal.capabilities.analog_channels
    got = []
    for k in range(ticks):
        hal.write_outputs(k, mask)
        if k % 8 == 0:
            hal.read_channels(k, (channel,), out)
            got.append(out[channel])
    return got


def test_the_registry_builds_it_and_open_is_safe() -> None:
    cfg = load_config(None, SUSPENDED)
    hal = create_hal("sim", cfg)
    assert isinstance(hal, SimHal)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    assert hal.last_mask == 0 and not any(hal.pneumatics.valve_energized())
    hal.close()


def test_air_in_the_extensor_and_in_the_flexor_move_the_joint_opposite_ways() -> None:
    cfg = load_config(None, SUSPENDED)
    joint = cfg.robot.joints[3]  # L1.ctf
    results = {}
    for side, valve in (("ext", joint.extensor_valve), ("flex", joint.flexor_valve)):
        hal = SimHal(cfg)
        hal.open(VirtualClock(cfg.llc.tick_hz))
        counts = drive(hal, 2400, 1 << valve, joint.pot_channel)  # 0.3 s
        hal.close()
        results[side] = counts[-1] - counts[0]
    assert results["ext"] > 20 and results["flex"] < -20, results


def test_the_same_config_gives_the_same_counts() -> None:
    cfg = load_config(None, ["llc.hal=sim"])
    runs = []
    for _ in range(2):
        hal = SimHal(cfg)
        hal.open(VirtualClock(cfg.llc.tick_hz))
        runs.append(drive(hal, 800, 0b1010 << 8, cfg.robot.joints[4].pot_channel))
        hal.close()
    assert runs[0] == runs[1]


def test_strain_channels_read_the_feet_standing_on_the_ground() -> None:
    cfg = load_config(None, ["llc.hal=sim"])
    hal = SimHal(cfg)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    strain = cfg.robot.legs[0].strain_channels
    out = [0] * cfg.robot.adc.channels
    for k in range(800):
        hal.write_outputs(k, 0)
    hal.read_channels(800, strain, out)
    hal.close()
    assert any(abs(out[ch] - 2048) > 5 for ch in strain)  # the ground pushes on the foot


def test_a_shove_from_config_pushes_the_body_and_truth_reports_it() -> None:
    pushed = load_config(None, ["llc.hal=sim", "sim.shoves=[[0.05, 300.0, 0.0, 0.0, 0.05]]"])
    still = load_config(None, ["llc.hal=sim"])
    xs = []
    for cfg in (pushed, still):
        hal = SimHal(cfg)
        hal.open(VirtualClock(cfg.llc.tick_hz))
        drive(hal, 1600, 0, 0)  # 0.2 s, valves off
        truth = hal.truth()
        hal.close()
        xs.append(truth["body_pose"][0])  # type: ignore[index]
        assert len(truth["chamber_pressures_pa"]) == 48  # type: ignore[arg-type]
    assert xs[0] > xs[1] + 0.005  # pushed forward (+x)


def test_the_lockstep_sim_runs_the_whole_robot_on_the_sim_hal(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--speed", "max", "--hal", "sim", "--duration", "0.5", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["hal"] == "sim" and s["ticks"] == 4000 and s["valves_safe_at_end"] is True
    assert s["sensor_frames_received"] == s["sensor_frames_sent"] == 40 and s["watchdog_trips"] == 0
    # 100 Hz from tick 0 to 3920: the step to tick 4000 is still pending (sim.spread_ticks)
    assert s["truth_rows"] == 50 and 0.0 < s["body_pose_end"]["z"] < 0.5


def test_the_default_plant_is_the_virtual_robot_and_the_rig_has_no_body(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--speed", "max", "--duration", "0.1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["hal"] == "sim"
    assert main(["sim", "--speed", "max", "--hal", "rig", "--duration", "0.1", "--json"]) == 0
    assert "body_pose_end" not in json.loads(capsys.readouterr().out)


def test_bad_shoves_and_terrain_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    bad = "sim.shoves=[[0.1, 1.0, 0.0, 0.0, 0.0]]"
    assert main(["sim", "--speed", "max", "--hal", "sim", "--set", bad]) == 2
    assert "shoves[0]" in capsys.readouterr().err


@pytest.mark.parametrize("spread", [0, 2])
def test_no_tick_does_both_the_air_and_the_rigid_body_unless_told_to(spread: int) -> None:
    cfg = load_config(None, ["llc.hal=sim", f"sim.spread_ticks={spread}"])
    hal = SimHal(cfg)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    work: list[tuple[int, str]] = []
    air, body = hal.pneumatics.advance, hal.mechanics.step
    hal.pneumatics.advance = lambda *a: (work.append((tick, "air")), air(*a))[1]  # type: ignore[method-assign]
    hal.mechanics.step = lambda *a: (work.append((tick, "body")), body(*a))[1]  # type: ignore[method-assign]
    for tick in range(80):
        hal.write_outputs(tick, 0)
    hal.close()
    air_ticks = [t for t, w in work if w == "air"]
    body_ticks = [t for t, w in work if w == "body"]
    assert air_ticks == list(range(8, 80, 8))
    assert body_ticks == [t + spread for t in air_ticks if t + spread < 80]
