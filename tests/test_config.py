"""The config: the packaged Robot 3 description, overrides, and every way a config is refused."""

from __future__ import annotations

import contextlib
import math
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from config import ConfigError, build_slot_plan, load_config
from config.loader import packaged_config_text


def test_packaged_config_describes_robot3() -> None:
    cfg = load_config()
    legs = Counter(j.leg for j in cfg.robot.joints)
    assert legs == {"L1": 5, "R1": 5, "L2": 4, "R2": 4, "L3": 3, "R3": 3}
    assert cfg.robot.valves == 48 and cfg.robot.adc.channels == 42 and cfg.robot.adc.bits == 12
    valves = sorted(v for j in cfg.robot.joints for v in (j.extensor_valve, j.flexor_valve))
    assert valves == list(range(48))
    strain = sorted(ch for leg in cfg.robot.legs for ch in leg.strain_channels)
    pots = sorted(j.pot_channel for j in cfg.robot.joints)
    assert sorted(strain + pots) == list(range(42)) and len(strain) == 18
    assert sum(j.cylinder.count for j in cfg.robot.joints) == 36  # as on Robot 3
    assert cfg.llc.ticks_per_period == 100 and cfg.llc.open_delay_ticks == 32
    for j in cfg.robot.joints:
        assert j.cylinder.extensor_area_m2 > j.cylinder.flexor_area_m2 > 0
        assert -math.pi <= j.min_rad < j.max_rad <= math.pi


def test_default_slot_table_staggers_the_joints_through_the_frame() -> None:
    plan = build_slot_plan(load_config())
    assert plan.samples_per_frame == 42 and plan.max_channels_per_slot == 1
    # one channel every other tick: 4 kHz peak, 3360 Hz mean at 80 Hz (seed 6.2)
    sampled = [t for t, chs in enumerate(plan.slot_channels) if chs]
    assert sampled == list(range(0, 84, 2))
    assert len(set(plan.joint_phase)) == 24  # every joint's period begins at its own tick
    assert all(p == last + 1 for p, last in zip(plan.joint_phase, plan.joint_last_sample, strict=True))


def test_overrides_are_typed_and_applied() -> None:
    cfg = load_config(None, ["llc.pulse_scheme=predicted", "llc.pwm_hz=50",
                             "robot.joints.3.max_rad=1.25", "rig.noise_counts=2"])
    assert cfg.llc.pulse_scheme == "predicted"
    assert cfg.llc.ticks_per_period == 160
    assert cfg.robot.joints[3].max_rad == 1.25
    assert cfg.rig.noise_counts == 2.0


@pytest.mark.parametrize(
    ("override", "key", "reason"),
    [
        ("llc.tick_hz=8001", "llc", "not a multiple of pwm_hz"),
        ("llc.pwm_hz=120", "llc", "pwm_hz must be 50..100"),
        ("llc.pulse_scheme=sawtooth", "llc.pulse_scheme", "is not one of"),
        ("llc.tick_hz=fast", "llc.tick_hz", "expected an integer"),
        ("llc.tick_hz=8000.5", "llc.tick_hz", "expected an integer"),
        ("llc.bogus=1", "llc.bogus", "unknown key"),
        ("nosuch.key=1", "nosuch", "unknown key"),
        ("realtime.gc_freeze=1", "realtime.gc_freeze", "expected true or false"),
        ("llc.open_delay_s=0.02", "llc", "shorter than one PWM period"),
        ("robot.joints.99.max_rad=1", "robot.joints.99.max_rad", "outside 0..23"),
        ("robot.joints.2.extensor_valve=0", "robot", "already used"),
        ("robot.joints.2.pot_channel=41", "robot", "already used"),
        ("robot.joints.2.min_rad=3", "robot.joints.2", "min_rad must be < max_rad"),
        ("sim.valve_variability=1.5", "sim", "valve_variability must be 0..1"),
        ("llc.pwm_hz=100", "llc.slots", "do not fit"),
        ("llc.slots.table=[[0, 1], [0, 2]]", "llc.slots.table", "appears twice"),
        ("llc.slots.table=[[0, 1, 1]]", "llc.slots.table", "sampled twice"),
        ("llc.slots.table=[[100, 1]]", "llc.slots.table", "outside the frame"),
        ("llc.slots.table=[[0, 1]]", "llc.slots", "never samples"),
        ("llc.slots.table=[[0, 99]]", "llc.slots.table", "does not exist"),
        ("llc.hal", "llc.hal", "dotted.key=value"),
    ],
)
def test_bad_values_are_refused_naming_the_key(override: str, key: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, [override])
    err = info.value
    assert err.key == key, str(err)
    assert reason in err.reason, str(err)
    assert "robot3.toml" in err.source  # names the file it came from


def test_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(packaged_config_text().replace("tick_hz = 8000", "tick_hz = 7999"))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value) and "tick_hz 7999" in str(info.value)


def test_syntax_errors_and_missing_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[llc\n")
    with pytest.raises(ConfigError, match="syntax"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_an_explicit_slot_table_sets_the_phases() -> None:
    cfg = load_config()
    order = [ch for leg in cfg.robot.legs for ch in leg.strain_channels]
    order += [j.pot_channel for j in cfg.robot.joints]
    # strain gages first, then two pots per tick
    rows = [[t, ch] for t, ch in enumerate(order[:18])]
    rows += [[18 + i, order[18 + 2 * i], order[19 + 2 * i]] for i in range(12)]
    table = "[" + ", ".join("[" + ", ".join(map(str, r)) + "]" for r in rows) + "]"
    plan = build_slot_plan(load_config(None, [f"llc.slots.table={table}"]))
    assert plan.max_channels_per_slot == 2
    assert plan.joint_phase[0] == 19 and plan.joint_phase[1] == 19  # pots 0 and 1 share tick 18
    assert plan.joint_phase[23] == 30


@given(st.text(min_size=1, max_size=20))
def test_any_override_text_either_loads_or_is_a_config_error(text: str) -> None:
    with contextlib.suppress(ConfigError):
        load_config(None, [f"llc.pwm_hz={text}"])
