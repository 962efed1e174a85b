"""The rate gyro (issue 23's heading hold): config, the plant's model, the ADC channel, the
HLC's heading, and the walk holding its heading on the plant's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from config.errors import ConfigError
from config.slots import build_slot_plan
from hlc.posture.estimate import reference_footholds, under_yaw
from hlc.posture.heading import FAIL_AFTER, GyroHeading
from kinematics.legs import LegKinematics
from sim_backend.gyro import GyroModel, body_z_rate
from sim_backend.sensors import Sensors

GYRO = ["robot.gyro.enabled=true", "robot.adc.channels=43"]
CFG = load_config(None, GYRO)


def test_the_gyro_is_off_by_default_and_needs_an_adc_input_of_its_own() -> None:
    assert load_config().robot.gyro.enabled is False
    with pytest.raises(ConfigError, match="gyro"):
        load_config(None, ["robot.gyro.enabled=true"])  # channel 42 of a 42-channel ADC
    with pytest.raises(ConfigError, match="already used"):
        load_config(None, [*GYRO, "robot.gyro.channel=0"])  # a strain gage's
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(None, ["robot.gyro.full_scale_deg_s=150"])
    for bad in ("robot.gyro.full_scale_rad_s=0", "sim.gyro.noise_rad_s=-0.1", "sim.gyro.bias_rad_s=2",
                "sim.gyro.bandwidth_hz=nan"):
        with pytest.raises(ConfigError):
            load_config(None, [bad])


def test_the_slot_table_samples_the_gyro_last_and_moves_no_joint() -> None:
    off, on = build_slot_plan(load_config()), build_slot_plan(CFG)
    assert on.joint_phase == off.joint_phase and on.joint_last_sample == off.joint_last_sample
    assert [t for t, chs in enumerate(on.slot_channels) if 42 in chs] == [84]
    with pytest.raises(ConfigError, match="never sampled"):
        build_slot_plan(load_config(None, [*GYRO, "llc.slots.table=[[0, 0]]"]))


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.1, 3.1), st.floats(-3.0, 3.0))
def test_the_body_rate_is_the_angular_velocity_about_the_body_s_own_z(roll: float, pitch: float,
                                                                      yaw: float, w: float) -> None:
    cy, sy, cp, sp, cr, sr = (math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch),
                              math.cos(roll), math.sin(roll))
    rot = (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
           @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))
    about_z = rot @ np.array([0.0, 0.0, w])  # spinning about its own z, and about its x besides
    about_x = rot @ np.array([0.7, 0.0, 0.0])
    velocity = np.concatenate((np.zeros(3), about_z + about_x))
    assert body_z_rate((0, 0, 0, roll, pitch, yaw), velocity) == pytest.approx(w, abs=1e-9)


class _Spin:
    def __init__(self, w: float) -> None:
        self.w = w

    def body_pose(self) -> tuple[float, float, float, float, float, float]:
        return (0.0, 0.0, 0.2, 0.0, 0.0, 0.0)

    def body_velocity(self) -> np.ndarray:
        return np.array((0.0, 0.0, 0.0, 0.0, 0.0, self.w))


def test_the_model_reads_rate_plus_bias_through_its_filter_and_repeats_with_its_seed() -> None:
    quiet = load_config(None, [*GYRO, "sim.gyro.noise_rad_s=0", "sim.gyro.bias_rad_s=0.01"])
    g = GyroModel(quiet)
    assert g.value(0) == pytest.approx(g.mid + 0.01 * g.counts_per_rad_s)  # at rest: the bias
    for _ in range(200):  # 0.2 s at 1 kHz: 50 time constants of a 40 Hz filter
        g.follow(_Spin(1.0))
    assert quiet.robot.gyro.rate_of_counts(g.value(0), 12) == pytest.approx(1.01, rel=1e-6)
    a, b = GyroModel(CFG), GyroModel(CFG)
    assert [a.value(k) for k in range(50)] == [b.value(k) for k in range(50)]
    spread = np.std([a.value(k) for k in range(4000)]) / a.counts_per_rad_s
    assert spread == pytest.approx(CFG.sim.gyro.noise_rad_s, rel=0.1)


def test_the_gyro_channel_goes_through_the_adc_chain_and_its_faults() -> None:
    fault = 'sim.sensors.faults=[{channel = 42, kind = "saturate_high", time_s = 0.001}]'
    cfg = load_config(None, [*GYRO, fault])
    sensors, gyro = Sensors(cfg), GyroModel(cfg)
    sensors.attach(42, gyro.value)
    q, feet = np.zeros(24), [[0.0] * 3] * 6
    assert 0 < sensors.sample(0, 42, q, feet) < 4095
    assert sensors.sample(100, 42, q, feet) == 4095
    with pytest.raises(ValueError):
        sensors.attach(0, gyro.value)  # a strain gage's channel is wired already


def counts_of(rate: float) -> float:
    mid = 4095 / 2.0
    return mid + rate * mid / CFG.robot.gyro.full_scale_rad_s


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.05, 0.05), st.floats(-0.3, 0.3), st.floats(0.0, 0.02))
def test_the_bias_is_learned_against_the_planted_feet_and_the_walk_integrates_the_rest(
        bias: float, turn: float, rock: float) -> None:
    """Standing, the body rocks (the feet see it, the gyro too, plus its bias): the bias is
    learned however it rocks; walking, the heading is the integral of the true rate."""
    h, dt = GyroHeading(CFG.robot.gyro, 12), 1.0 / 80
    yaw = 0.0
    for k in range(160):  # 2 s standing, rocking
        rate = rock * 2 * math.pi * math.cos(2 * math.pi * k * dt)
        yaw += rate * dt
        src = h.advance(counts_of(rate + bias), dt, planted=True)
        h.observe(yaw, src(yaw), settled=True, dt=dt)
    assert h.bias == pytest.approx(bias, abs=2e-4)  # a 12-bit count is 1.3e-3 rad/s
    start = h.yaw
    for _ in range(400):  # 5 s walking, turning at `turn` (the feet see nothing)
        src = h.advance(counts_of(turn + bias), dt, planted=False)
        h.observe(0.0, src(0.0), settled=False, dt=dt)
    assert h.yaw - start == pytest.approx(5.0 * turn, abs=5 * 2e-4 + 0.002)


def test_a_railed_gyro_is_not_integrated_and_then_given_up_for_the_feet() -> None:
    h, dt = GyroHeading(CFG.robot.gyro, 12), 1.0 / 80
    src = h.advance(counts_of(0.2), dt, planted=False)
    h.observe(0.0, src(0.0), False, dt)
    moved = h.yaw
    for k in range(FAIL_AFTER - 1):
        src = h.advance(4095.0 if k % 2 else math.nan, dt, planted=False)
        h.observe(0.0, src(0.0), False, dt)
        assert h.yaw == moved and not h.failed  # a fault never moves the heading
    src = h.advance(0.0, dt, planted=False)
    assert h.failed and h.faults == FAIL_AFTER
    assert src(0.3) == pytest.approx(0.3 + h.offset)  # the feet's yaw from here on


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2))
def test_the_fit_under_a_given_yaw_is_exact_for_feet_on_their_footholds(psi: float, x: float,
                                                                        y: float) -> None:
    ref = reference_footholds(LegKinematics(CFG.robot))
    c, s = math.cos(psi), math.sin(psi)
    world = ref @ np.array([[c, s], [-s, c]]) + (x, y)  # the feet, body at (x, y, psi)
    level = np.zeros((6, 3))
    level[:, :2] = ref
    from hlc.posture.estimate import ZERO_ESTIMATE

    est = under_yaw(ZERO_ESTIMATE, level, world, np.ones(6, dtype=bool), lambda feet: psi)
    assert (est.x, est.y, est.yaw) == pytest.approx((x, y, psi), abs=1e-12)


def test_the_walk_holds_its_heading_with_the_gyro_on_the_plant_s_truth() -> None:
    """12 s of walking in lockstep (without the gyro the true heading was 7.5 deg off by 10 s,
    the feet's estimate within 2 deg of 0): with it the mean heading stays within the target,
    and what the HLC believes is the truth to a degree (its bias learned while standing)."""
    from hlc.judges import judge_for
    from hlc.posture_scenarios import build_posture_scenario, scenario_overrides
    from timeline.lockstep import run_lockstep

    cfg = load_config(None, [*scenario_overrides("walk"), *GYRO])
    sc = build_posture_scenario("walk", cfg)
    judge = judge_for(sc)
    errors: list[float] = []

    def observe(period: int, hal: object) -> None:
        judge.observe(period, hal)  # type: ignore[arg-type]
        last = sc.controller.last
        if last is not None and last.plan.phase == "walking":
            errors.append(abs(last.estimate.yaw - hal.body_pose()[5]))  # type: ignore[attr-defined]

    run_lockstep(cfg, sc, 15.0, consume=lambda f: None, observe=observe)
    f = judge.figures()
    assert not f["fell"] and f["travel_m"] > 0.4, f
    assert abs(f["heading_drift_deg"]) < 2.5, f  # target 3 deg; measured 1.7 (the wobble is lopsided)
    assert math.degrees(max(errors)) < 1.0
    heading = sc.controller.heading
    assert heading is not None and not heading.failed and heading.faults == 0
    assert heading.bias == pytest.approx(cfg.sim.gyro.bias_rad_s, abs=0.002)
