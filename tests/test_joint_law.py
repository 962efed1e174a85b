"""llc.control.joint_law.SpringLaw: hand-computed control-law values, the velocity filter, the
joint-limit ramp, sensor faults (also injected through the simulator's sensor model) and a
hypothesis sweep that no input gives a bad duty or drives a joint past its limit."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import Robot3Config, load_config
from config.schema import SensorFaultConfig
from llc.control.joint_law import (
    FAULT_JUMP,
    FAULT_NONE,
    FAULT_NUMERIC,
    FAULT_RAIL_HIGH,
    FAULT_RAIL_LOW,
    MODE_DISABLED,
    MODE_OPEN_LOOP,
    MODE_POSITION,
    MODE_POSITION_FF,
    SpringLaw,
)
from llc.control.valve_curve import ValveCurves, eq20
from llc.scheduler import TickScheduler
from sim_backend.sensors import Sensors

# The hand computations below take a pot spanning exactly the joint range (counts 0 and 4095 at
# its stops); tests/test_pot_margin.py covers the packaged robot's margin beyond them.
CFG = load_config(None, ["robot.adc.pot_margin_rad=0"])
P = 689_476.0
ARM = 0.02  # m, a constant moment arm keeps the hand computation short
J0 = CFG.robot.joints[0]  # L1.bc_gamma: -0.6981..0.6981 rad, pot 0, valves 0/1, 3/4" bore, 1/4" rod
FULL = 4095
SCALE = (J0.max_rad - J0.min_rad) / FULL  # rad per count
ALPHA = 1.0 - math.exp(-2.0 * math.pi * 10.0 / 80.0)  # the default 10 Hz filter at 80 Hz PWM


def constant_arm(joint: int, q: float) -> float:
    return ARM


def make_law(**options: Any) -> SpringLaw:
    return SpringLaw.from_config(CFG, constant_arm, P, **options)


def raw_with(counts: int, channel: int = 0) -> list[int]:
    raw = [2048] * CFG.robot.adc.channels
    raw[channel] = counts
    return raw


def q_of(counts: float) -> float:
    return J0.min_rad + counts * SCALE


def counts_of(q: float) -> int:
    return round((q - J0.min_rad) / SCALE)


def eq21(f: float) -> float:  # written out again here, not imported: the test's own hand
    return 43.0 - 10.0 * math.log(1.03 / (f + 0.13) - 1.0)


# ---- hand-computed values ------------------------------------------------------------------
def test_extensor_side_by_hand() -> None:
    law = make_law()
    law.publish(0, MODE_POSITION_FF, q_set=0.2, stiffness=10.0, damping=3.0, tau_ff=0.5)
    duty = law.duty(0, 0, 0, raw_with(2048))  # first period: qdot = 0, so B plays no part
    q = -0.6981 + 2048 * 1.3962 / 4095
    assert law.q[0] == pytest.approx(q) and q == pytest.approx(0.000170, abs=1e-6)
    tau = 10.0 * (0.2 - q) + 0.5  # 2.4983 N m
    force = tau / 0.02  # 124.91 N, positive: the extensor
    area_ext = math.pi / 4 * 0.01905**2  # 2.8502e-4 m^2
    f_norm = force / (P * area_ext)  # 0.6356 of 196.5 N
    assert (tau, force, f_norm) == pytest.approx((2.4983, 124.915, 0.63565), rel=1e-4)
    assert law.torque[0] == pytest.approx(tau) and law.force[0] == pytest.approx(force)
    assert duty is not None
    assert duty[0] == pytest.approx(eq21(f_norm)) and duty[0] == pytest.approx(53.634, abs=1e-3)
    assert duty[1] == 0.0  # no coactivation: the flexor is vented


def test_flexor_side_with_coactivation_by_hand() -> None:
    law = make_law()
    law.publish(0, MODE_POSITION, q_set=-0.2, stiffness=10.0, tau_ff=5.0, coactivation=30.0)
    duty = law.duty(0, 0, 0, raw_with(2048))
    q = q_of(2048)
    tau = 10.0 * (-0.2 - q)  # MODE_POSITION: tau_ff is not applied
    force = tau / ARM  # -100.09 N: the flexor
    area_ext = math.pi / 4 * 0.01905**2
    area_flex = math.pi / 4 * (0.01905**2 - 0.00635**2)
    f30 = 1.03 / (1 + math.exp(4.3 - 0.1 * 30)) - 0.13  # the extensor at 30 % pushes 0.0906 x 196.5 N
    need = (-force + f30 * P * area_ext) / (P * area_flex)  # the flexor's share on top of it
    assert (force, f30, need) == pytest.approx((-100.085, 0.09059, 0.67487), rel=1e-4)
    assert duty is not None
    assert duty[0] == 30.0
    assert duty[1] == pytest.approx(eq21(need)) and duty[1] == pytest.approx(55.740, abs=1e-3)
    # by the valve curve, the net force is what the torque asked for
    net = eq20(duty[0]) * P * area_ext - eq20(duty[1]) * P * area_flex
    assert net == pytest.approx(force)


def test_zero_torque_with_coactivation_balances() -> None:
    law = make_law()
    q = q_of(2048)
    law.publish(0, MODE_POSITION, q_set=q, stiffness=10.0, coactivation=30.0)
    duty = law.duty(0, 0, 0, raw_with(2048))
    assert duty is not None and duty[0] == 30.0 and duty[1] > 30.0  # smaller flexor area
    ext = eq20(duty[0]) * P * J0.cylinder.extensor_area_m2
    flex = eq20(duty[1]) * P * J0.cylinder.flexor_area_m2
    assert ext - flex == pytest.approx(0.0, abs=1e-9)


def test_saturated_side_lowers_coactivation() -> None:
    law = make_law()
    law.publish(0, MODE_POSITION_FF, q_set=q_of(2048), stiffness=0.0, tau_ff=-190.0 * ARM * 0.9,
                coactivation=100.0)  # the flexor cannot give 171 N + the extensor's 176 N
    duty = law.duty(0, 0, 0, raw_with(2048))
    assert duty is not None and duty[1] == 100.0 and duty[0] < 100.0
    net = (law.curves.curve(0).force(duty[0]) * P * J0.cylinder.extensor_area_m2
           - law.curves.curve(1).force(duty[1]) * P * J0.cylinder.flexor_area_m2)
    assert net < 0.0  # still pulls the way the torque asks


def test_lookup_table_replaces_the_valve_curve() -> None:
    curves = ValveCurves()
    curves.set_table(0, [0, 20, 100], [0.0, 0.0, 1.0])  # extensor of joint 0: linear from 20 %
    law = SpringLaw.from_config(CFG, constant_arm, P, curves)
    law.publish(0, MODE_POSITION_FF, q_set=q_of(2048), tau_ff=0.5 * P * J0.cylinder.extensor_area_m2 * ARM)
    duty = law.duty(0, 0, 0, raw_with(2048))
    assert duty is not None and duty[0] == pytest.approx(60.0)  # F/F_max = 0.5 -> 20 + 80 x 0.5


def test_open_loop_and_disabled_modes() -> None:
    law = make_law()
    assert law.duty(0, 0, 0, raw_with(2048)) is None  # the default: disabled
    law.publish(0, MODE_OPEN_LOOP, extensor_duty=12.5, flexor_duty=70.0)
    assert law.duty(0, 0, 1, raw_with(2048)) == (12.5, 70.0)
    law.publish(0, MODE_DISABLED)
    assert law.duty(0, 0, 2, raw_with(2048)) is None


# ---- velocity filter -----------------------------------------------------------------------
def test_velocity_filter_step_response() -> None:
    law = make_law()  # disabled: the estimate runs anyway
    for period in range(3):
        law.duty(0, 0, period, raw_with(2000))
        assert law.qdot[0] == 0.0
    law.duty(0, 0, 3, raw_with(2100))  # a 100-count step
    step = 100 * SCALE * 80.0  # the difference quotient, rad/s
    assert law.qdot[0] == pytest.approx(ALPHA * step)
    assert pytest.approx(0.5441, abs=1e-4) == ALPHA
    for k in range(1, 6):
        law.duty(0, 0, 3 + k, raw_with(2100))
        assert law.qdot[0] == pytest.approx(ALPHA * step * (1 - ALPHA) ** k)


def test_velocity_filter_follows_a_ramp_and_damps() -> None:
    law = make_law()
    law.publish(0, MODE_POSITION, q_set=q_of(2048), stiffness=0.0, damping=2.0)
    for period in range(20):
        law.duty(0, 0, period, raw_with(1500 + 10 * period))
    slope = 10 * SCALE * 80.0
    assert law.qdot[0] == pytest.approx(slope, rel=1e-6)
    assert law.torque[0] == pytest.approx(-2.0 * slope, rel=1e-6)  # damping opposes the motion


# ---- joint limits --------------------------------------------------------------------------
def test_limit_ramp_near_the_upper_limit() -> None:
    margin = math.radians(5.0)
    c = counts_of(J0.max_rad - margin / 2)
    q = q_of(c)
    law = make_law()
    law.publish(0, MODE_POSITION, q_set=J0.max_rad, stiffness=10.0)  # toward the limit
    law.duty(0, 0, 0, raw_with(c))
    assert law.torque[0] == pytest.approx(10.0 * (J0.max_rad - q) * (J0.max_rad - q) / margin)
    assert (J0.max_rad - q) / margin == pytest.approx(0.5, abs=0.01)
    law.publish(0, MODE_POSITION, q_set=0.0, stiffness=10.0)  # away from it: untouched
    law.duty(0, 0, 1, raw_with(c))
    assert law.torque[0] == pytest.approx(10.0 * (0.0 - q))
    c_out = counts_of(J0.max_rad - 2 * margin)  # outside the margin: untouched
    law.publish(0, MODE_POSITION, q_set=J0.max_rad, stiffness=10.0)
    law.clear_faults(0)  # (a fresh start: no jump check against the last reading)
    law.duty(0, 0, 2, raw_with(c_out))
    assert law.torque[0] == pytest.approx(10.0 * (J0.max_rad - q_of(c_out)))


def test_limit_ramp_near_the_lower_limit_and_restoring_beyond() -> None:
    inset = 0.1
    law = make_law(limit_inset_rad=inset, limit_stiffness=30.0)
    lo = J0.min_rad + inset
    law.publish(0, MODE_POSITION_FF, q_set=J0.min_rad, stiffness=10.0, tau_ff=-1.0)
    c = counts_of(lo - 0.05)  # beyond the law's lower limit
    law.duty(0, 0, 0, raw_with(c))
    assert law.torque[0] == pytest.approx(30.0 * (lo - q_of(c)))  # toward-limit torque dropped
    law.clear_faults(0)
    c = counts_of(lo + math.radians(5.0) / 4)
    law.duty(0, 0, 1, raw_with(c))
    toward = 10.0 * (J0.min_rad - q_of(c)) - 1.0
    assert law.torque[0] == pytest.approx(toward * (q_of(c) - lo) / math.radians(5.0))


def test_restoring_torque_beyond_the_upper_limit() -> None:
    inset = 0.1
    law = make_law(limit_inset_rad=inset, limit_stiffness=30.0)
    hi = J0.max_rad - inset
    law.publish(0, MODE_POSITION_FF, q_set=J0.max_rad, stiffness=10.0, tau_ff=2.0)  # pushes up
    c = counts_of(hi + 0.04)
    duty = law.duty(0, 0, 0, raw_with(c))
    assert law.torque[0] == pytest.approx(-30.0 * (q_of(c) - hi))  # only the restoring torque
    assert duty is not None and duty[0] == 0.0 and duty[1] > 23.0  # the flexor pulls back
    law.publish(0, MODE_POSITION, q_set=0.0, stiffness=10.0)  # a command back is kept, plus restoring
    law.duty(0, 0, 1, raw_with(c))
    assert law.torque[0] == pytest.approx(10.0 * (0.0 - q_of(c)) - 30.0 * (q_of(c) - hi))


# ---- faults --------------------------------------------------------------------------------
@pytest.mark.parametrize(("counts", "code"), [(0, FAULT_RAIL_LOW), (4095, FAULT_RAIL_HIGH)])
def test_saturated_reading_faults_and_latches(counts: int, code: int) -> None:
    law = make_law()
    law.publish(0, MODE_OPEN_LOOP, extensor_duty=50.0, flexor_duty=50.0)  # even open loop
    assert law.duty(0, 0, 0, raw_with(2048)) == (50.0, 50.0)
    assert law.duty(0, 0, 1, raw_with(counts)) is None
    assert law.faults[0] == code and law.fault_counts[0] == 1
    assert law.duty(0, 0, 2, raw_with(2048)) is None  # latched
    assert law.faults[1] == FAULT_NONE
    law.clear_faults(0)
    assert law.duty(0, 0, 3, raw_with(2048)) == (50.0, 50.0)


def test_slipped_pot_faults() -> None:
    law = make_law()  # max_jump_rad 0.25 = 733 counts per period on this joint
    law.publish(0, MODE_POSITION, q_set=0.0, stiffness=5.0)
    assert law.duty(0, 0, 0, raw_with(2000)) is not None
    assert law.duty(0, 0, 1, raw_with(2700)) is not None  # 700 counts: a fast but real move
    assert law.duty(0, 0, 2, raw_with(1900)) is None  # 800 counts: slipped
    assert law.faults[0] == FAULT_JUMP


def test_bad_moment_arm_faults() -> None:
    for bad in (0.0, -0.01, math.nan, math.inf):
        def arm(joint: int, q: float, bad: float = bad) -> float:
            return bad
        law = SpringLaw.from_config(CFG, arm, P)
        law.publish(0, MODE_POSITION, q_set=0.3, stiffness=5.0)
        assert law.duty(0, 0, 0, raw_with(2048)) is None
        assert law.faults[0] == FAULT_NUMERIC


def test_stuck_pot_is_not_detected() -> None:
    # documented limitation: a still joint and a stuck pot read the same
    law = make_law()
    law.publish(0, MODE_POSITION, q_set=0.3, stiffness=5.0)
    for period in range(50):
        assert law.duty(0, 0, period, raw_with(2048)) is not None
    assert law.faults[0] == FAULT_NONE


@pytest.mark.parametrize(("kind", "offset", "code"), [
    ("slip", 1000.0, FAULT_JUMP), ("saturate_high", 0.0, FAULT_RAIL_HIGH),
    ("saturate_low", 0.0, FAULT_RAIL_LOW)])
def test_simulated_sensor_faults(kind: str, offset: float, code: int) -> None:
    import dataclasses

    fault = SensorFaultConfig(channel=J0.pot_channel, kind=kind, time_s=0.1, offset_counts=offset)  # type: ignore[arg-type]
    sensors_cfg = dataclasses.replace(CFG.sim.sensors, faults=(fault,), noise_counts=2.0)
    cfg = dataclasses.replace(CFG, sim=dataclasses.replace(CFG.sim, sensors=sensors_cfg))
    sensors = Sensors(cfg)
    law = SpringLaw.from_config(cfg, constant_arm, P)
    law.publish(0, MODE_POSITION, q_set=0.2, stiffness=5.0)
    angles, feet = np.zeros(len(cfg.robot.joints)), np.zeros((6, 3))
    raw = [2048] * cfg.robot.adc.channels
    ticks = cfg.llc.ticks_per_period
    results = []
    for period in range(16):  # 0.2 s at 80 Hz; the fault starts at tick 800 (period 8)
        raw[J0.pot_channel] = sensors.sample(period * ticks, J0.pot_channel, angles, feet)
        results.append(law.duty(0, period * ticks, period, raw))
    assert all(r is not None for r in results[:8])
    assert all(r is None for r in results[8:])
    assert law.faults[0] == code


# ---- publication -----------------------------------------------------------------------------
@pytest.mark.parametrize(("fields", "words"), [
    ({"q_set": math.nan}, "q_set must be finite"),
    ({"q_set": 0.8}, "q_set 0.8 is outside"),
    ({"stiffness": math.inf}, "stiffness must be finite"),
    ({"stiffness": -1.0}, "stiffness -1 is outside"),
    ({"damping": 1e6}, "damping 1e\\+06 is outside"),
    ({"tau_ff": -math.inf}, "tau_ff must be finite"),
    ({"coactivation": 101.0}, "coactivation 101 is outside"),
    ({"extensor_duty": -0.5}, "extensor_duty -0.5 is outside"),
    ({"flexor_duty": "50"}, "flexor_duty must be a number"),
    ({"stiffness": True}, "stiffness must be a number"),
])
def test_publish_refuses_bad_values(fields: dict[str, object], words: str) -> None:
    law = make_law()
    law.publish(0, MODE_POSITION, q_set=0.1, stiffness=2.0)
    before = law.command(0)
    with pytest.raises(ValueError, match=words) as info:
        law.publish(0, MODE_POSITION_FF, **fields)  # type: ignore[arg-type]
    assert "joint 0 (L1.bc_gamma)" in str(info.value)
    assert law.command(0) is before  # nothing half-installed


def test_publish_refuses_bad_mode_and_joint() -> None:
    law = make_law()
    with pytest.raises(ValueError, match="mode 7"):
        law.publish(3, 7)
    with pytest.raises(ValueError, match="joint 24 does not exist"):
        law.publish(24, MODE_DISABLED)


def test_runs_in_the_scheduler() -> None:
    law = make_law()
    for j, joint in enumerate(CFG.robot.joints):
        law.publish(j, MODE_POSITION, q_set=joint.min_rad + 0.3 * (joint.max_rad - joint.min_rad),
                    stiffness=8.0, damping=0.2, coactivation=25.0)
    sched = TickScheduler.from_config(CFG, law)
    sched.raw[:] = [1000 + 37 * ch for ch in range(len(sched.raw))]
    for tick in range(3 * sched.n):
        sched.step(tick)
    c = sched.counters
    assert c.law_runs >= 2 * 24 and c.law_errors == c.bad_duty == c.clamped_duty == 0
    assert not any(law.faults)


# ---- hypothesis: no input gives a bad duty or pushes past a limit ----------------------------
def _net_force(law: SpringLaw, cfg: Robot3Config, joint: int, duty: tuple[float, float]) -> float:
    jc = cfg.robot.joints[joint]
    ext = law.curves.curve(jc.extensor_valve).force(duty[0]) * P * jc.cylinder.extensor_area_m2
    flex = law.curves.curve(jc.flexor_valve).force(duty[1]) * P * jc.cylinder.flexor_area_m2
    return ext - flex


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(
    joint=st.integers(0, 23),
    # uniform counts, and counts near the rails where the limits act
    counts=st.lists(st.one_of(st.integers(0, 4095), st.integers(0, 700), st.integers(3400, 4095)),
                    min_size=1, max_size=6),
    mode=st.sampled_from([MODE_DISABLED, MODE_OPEN_LOOP, MODE_POSITION, MODE_POSITION_FF]),
    frac=st.floats(0.0, 1.0), k=st.floats(0.0, 1000.0), b=st.floats(0.0, 100.0),
    ff=st.floats(-200.0, 200.0), coact=st.floats(0.0, 100.0),
    d_ext=st.floats(0.0, 100.0), d_flex=st.floats(0.0, 100.0),
    arm=st.floats(1e-4, 0.1), inset=st.sampled_from([0.0, 0.05, 0.2]),
    table=st.booleans(),
)
def test_never_bad_duty_never_past_a_limit(joint: int, counts: Sequence[int], mode: int, frac: float,
                                           k: float, b: float, ff: float, coact: float, d_ext: float,
                                           d_flex: float, arm: float, inset: float, table: bool) -> None:
    jc = CFG.robot.joints[joint]
    curves = ValveCurves()
    if table:  # a measured-looking table on the extensor, Eq. (21) on the flexor
        curves.set_table(jc.extensor_valve, [0, 25, 60, 100], [0.0, 0.0, 0.5, 0.7])
    law = SpringLaw.from_config(CFG, lambda j, q: arm, P, curves, limit_inset_rad=inset)
    law.publish(joint, mode, q_set=jc.min_rad + frac * (jc.max_rad - jc.min_rad), stiffness=k, damping=b,
                tau_ff=ff, coactivation=coact, extensor_duty=d_ext, flexor_duty=d_flex)
    lo, hi = jc.min_rad + inset, jc.max_rad - inset
    for period, c in enumerate(counts):
        duty = law.duty(joint, 0, period, raw_with(c, jc.pot_channel))
        if duty is None:
            continue
        assert len(duty) == 2
        assert all(isinstance(d, float) and 0.0 <= d <= 100.0 for d in duty), duty
        if mode in (MODE_POSITION, MODE_POSITION_FF):
            q = law.q[joint]
            net = _net_force(law, CFG, joint, duty)
            tol = 1e-9 * P * jc.cylinder.extensor_area_m2
            if q >= hi:
                assert law.torque[joint] <= 0.0 and net <= tol, (q, hi, law.torque[joint], net)
            if q <= lo:
                assert law.torque[joint] >= 0.0 and net >= -tol, (q, lo, law.torque[joint], net)


@settings(max_examples=300, deadline=None)
@given(
    joint=st.integers(0, 23), beyond=st.floats(0.0, 1.0), upper=st.booleans(),
    mode=st.sampled_from([MODE_POSITION, MODE_POSITION_FF]),
    frac=st.floats(0.0, 1.0), k=st.floats(0.0, 1000.0), b=st.floats(0.0, 100.0),
    ff=st.floats(-200.0, 200.0), coact=st.floats(0.0, 100.0), arm=st.floats(1e-4, 0.1),
    moving=st.integers(-300, 300),  # within max_jump_rad on every joint
)
def test_beyond_a_limit_the_torque_points_back(joint: int, beyond: float, upper: bool, mode: int,
                                               frac: float, k: float, b: float, ff: float, coact: float,
                                               arm: float, moving: int) -> None:
    jc = CFG.robot.joints[joint]
    inset = 0.1
    law = SpringLaw.from_config(CFG, lambda j, q: arm, P, limit_inset_rad=inset)
    law.publish(joint, mode, q_set=jc.min_rad + frac * (jc.max_rad - jc.min_rad), stiffness=k, damping=b,
                tau_ff=ff, coactivation=coact)
    scale = (jc.max_rad - jc.min_rad) / FULL
    # a reading inside the inset band beyond the law's limit (not on a rail), reached by a move
    edge = jc.max_rad - beyond * inset if upper else jc.min_rad + beyond * inset
    c = min(max(round((edge - jc.min_rad) / scale), 1), FULL - 1)
    raw = raw_with(min(max(c - moving, 1), FULL - 1), jc.pot_channel)
    law.duty(joint, 0, 0, raw)
    raw[jc.pot_channel] = c
    duty = law.duty(joint, 0, 1, raw)
    assert duty is not None and all(0.0 <= d <= 100.0 for d in duty)
    net = _net_force(law, CFG, joint, duty)
    tol = 1e-9 * P * jc.cylinder.extensor_area_m2
    q = law.q[joint]
    if q >= jc.max_rad - inset:
        assert law.torque[joint] <= 0.0 and net <= tol, (q, law.torque[joint], net)
    if q <= jc.min_rad + inset:
        assert law.torque[joint] >= 0.0 and net >= -tol, (q, law.torque[joint], net)


def test_a_reading_after_skipped_periods_is_judged_by_the_time_that_passed() -> None:
    # a stall skipped two of the joint's slots (llc.runner's skip policy): the joint moved for
    # three periods with its valves held, so 1,500 counts is 500 a period, not a slip
    law = make_law()  # max_jump_rad 0.25 = 733 counts per period on this joint
    law.publish(0, MODE_POSITION, q_set=0.0, stiffness=5.0)
    assert law.duty(0, 0, 0, raw_with(1000)) is not None
    assert law.duty(0, 0, 3, raw_with(2500)) is not None
    assert law.faults[0] == FAULT_NONE
    moved = law.qdot[0]
    once = make_law()
    once.publish(0, MODE_POSITION, q_set=0.0, stiffness=5.0)
    once.duty(0, 0, 0, raw_with(1000))
    once.duty(0, 0, 1, raw_with(1500))
    assert moved == pytest.approx(once.qdot[0])  # the same speed: 500 counts a period
    # and a slip stays a slip: 1,500 counts in the next period
    assert law.duty(0, 0, 4, raw_with(4000)) is None
    assert law.faults[0] == FAULT_JUMP
