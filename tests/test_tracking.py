"""Set-point tracking (`llc.control.tracking`): velocity feed-forward with its lead, integral
action with its clamp, the spring law's hook, PARAM_SET 0x0400-0x0600 + j, and the joints'
damping measurement behind `robot3 calibrate joints` (`sim_backend.joint_damping`)."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from config import load_config
from llc.control.commanded import CommandedLaw
from llc.control.joint_law import FAULT_NUMERIC, MODE_POSITION_FF
from llc.control.tracking import SetpointTracking
from llc.params import LlcParams
from protocol import catalog as cat
from protocol.params import FF_LEAD_BASE, INTEGRAL_BASE, VELOCITY_FF_BASE

CFG = load_config()
HZ = CFG.llc.pwm_hz
finite = st.floats(-3.0, 3.0, allow_nan=False)


def run(tr: SetpointTracking, setpoints: list[float], q: float | list[float] = 0.0,
        joint: int = 0) -> list[float]:
    qs = q if isinstance(q, list) else [q] * len(setpoints)
    return [tr.torque(joint, s, qq) for s, qq in zip(setpoints, qs, strict=True)]


# ---- the terms -------------------------------------------------------------------------------
@given(st.lists(finite, min_size=1, max_size=40), finite)
def test_off_adds_exactly_nothing(setpoints: list[float], q: float) -> None:
    tr = SetpointTracking(2, HZ)
    assert all(t == 0.0 and math.copysign(1.0, t) == 1.0 for t in run(tr, setpoints, q))


@given(st.floats(-2.0, 2.0), st.floats(0.1, 50.0))
def test_a_ramp_gets_b_v_times_its_slope(slope: float, b_v: float) -> None:
    tr = SetpointTracking(1, HZ)
    tr.set_velocity_ff(0, b_v)
    out = run(tr, [slope * k / HZ for k in range(200)])
    assert out[0] == 0.0  # no previous set-point: no rate yet
    assert out[-1] == pytest.approx(b_v * slope, rel=1e-6, abs=1e-9)  # the filter has settled
    # and it gets there as a first-order low-pass: monotonically, never past
    # (up to the rounding of the difference quotients)
    assert all(abs(a) <= abs(b) * (1 + 1e-9) + 1e-12 for a, b in itertools.pairwise(out))


@given(st.floats(-20.0, 20.0), st.floats(0.01, 0.2))
def test_the_lead_adds_the_rate_to_come(accel: float, lead: float) -> None:
    tr = SetpointTracking(1, HZ)
    tr.set_velocity_ff(0, 1.0)
    tr.set_lead(0, lead)
    n = 400
    out = run(tr, [0.5 * accel * (k / HZ) ** 2 for k in range(n)])
    rate = tr.setpoint_rate[0]
    assert tr.setpoint_accel[0] == pytest.approx(accel, rel=1e-3, abs=1e-6)
    assert out[-1] == pytest.approx(rate + lead * accel, rel=1e-3, abs=1e-6)


def test_the_integral_grows_with_the_error_and_stops_at_its_clamp() -> None:
    tr = SetpointTracking(1, HZ, integral_limit_n_m=2.0)
    tr.set_integral_gain(0, 40.0)
    out = run(tr, [0.1] * 10)  # q = 0: error 0.1 rad
    assert out == pytest.approx([40.0 * 0.1 * (k + 1) / HZ for k in range(10)])
    out = run(tr, [0.1] * 1000)
    assert out[-1] == 2.0 and max(out) == 2.0
    out = run(tr, [-0.1] * 2000)  # and the other way
    assert out[-1] == -2.0
    tr.set_integral_gain(0, 0.0)  # off clears it
    assert tr.integral[0] == 0.0 and run(tr, [0.3]) == [0.0]


def test_reset_forgets_the_history() -> None:
    tr = SetpointTracking(1, HZ)
    tr.set_velocity_ff(0, 2.0)
    tr.set_integral_gain(0, 10.0)
    run(tr, [k * 0.01 for k in range(50)], q=-0.2)
    assert tr.setpoint_rate[0] != 0.0 and tr.integral[0] != 0.0
    tr.reset(0)
    assert (tr.setpoint_rate[0], tr.setpoint_accel[0], tr.integral[0]) == (0.0, 0.0, 0.0)
    assert run(tr, [5.0], q=5.0) == [0.0]  # a far set-point after the reset is no jump in rate


def test_bad_construction_is_refused() -> None:
    for args in ((0.0, 10.0, 1.0), (80.0, -1.0, 1.0), (80.0, 10.0, -1.0), (math.nan, 10.0, 1.0)):
        with pytest.raises(ValueError):
            SetpointTracking(1, *args)


# ---- in the law ------------------------------------------------------------------------------
def position_law() -> tuple[CommandedLaw, list[int]]:
    law = CommandedLaw.from_config(CFG)
    raw = [2048] * CFG.robot.adc.channels
    mids = [j.min_rad * 0.5 + j.max_rad * 0.5 for j in CFG.robot.joints]
    law.publish_position([MODE_POSITION_FF] * 24, mids, [(10.0, 0.5, 0.0)] * 24)
    return law, raw


def test_the_hook_is_in_the_law_and_off_is_bit_for_bit() -> None:
    law, raw = position_law()
    plain, _ = position_law()
    plain.spring.tracking = None
    for period in range(5):
        for j in range(24):
            assert law.duty(j, 0, period, raw) == plain.duty(j, 0, period, raw)
    assert law.tracking is not None
    law.tracking.set_integral_gain(3, 500.0)
    moved = [law.duty(3, 0, 5 + k, raw) for k in range(20)]
    same = [plain.duty(3, 0, 5 + k, raw) for k in range(20)]
    assert moved != same  # on, it acts


def test_a_non_finite_tracking_torque_faults_the_joint() -> None:
    law, raw = position_law()
    law.spring.tracking = lambda joint, q_set, q: math.nan if joint == 2 else 0.0
    assert law.duty(2, 0, 0, raw) is None and law.spring.faults[2] == FAULT_NUMERIC
    assert law.duty(1, 0, 0, raw) is not None


def test_entering_position_resets_the_joint() -> None:
    law, raw = position_law()
    assert law.tracking is not None
    law.tracking.set_integral_gain(0, 100.0)
    for p in range(30):
        law.duty(0, 0, p, [1000, *raw[1:]])
    assert law.tracking.integral[0] != 0.0
    law.enter_position(0)
    assert law.tracking.integral[0] == 0.0


# ---- PARAM_SET -------------------------------------------------------------------------------
@pytest.mark.parametrize(("base", "top", "attr"), [(VELOCITY_FF_BASE, 100.0, "velocity_ff"),
                                                   (INTEGRAL_BASE, 1000.0, "integral_gain"),
                                                   (FF_LEAD_BASE, 0.2, "lead_s")])
def test_params_set_get_and_refuse(base: int, top: float, attr: str) -> None:
    law = CommandedLaw.from_config(CFG)
    params = LlcParams(law, [j.name for j in CFG.robot.joints])
    assert law.tracking is not None
    for value in (0.0, top / 2, top):
        assert params.set(cat.ParamSet(txn=1, param_id=base + 7, value=value)).status == cat.STATUS_OK
        assert getattr(law.tracking, attr)[7] == value
        got = params.get(cat.ParamGet(txn=2, param_id=base + 7))
        assert got.status == cat.STATUS_OK and got.value == value
    for bad in (-0.01, top * 1.01, math.nan, math.inf):
        assert params.set(cat.ParamSet(txn=3, param_id=base + 7, value=bad)).status == cat.STATUS_OUT_OF_RANGE
    assert getattr(law.tracking, attr)[7] == top  # unchanged by the refusals
    assert params.set(cat.ParamSet(txn=4, param_id=base + 24, value=0.0)).status == cat.STATUS_UNKNOWN_PARAM
    assert all(v == 0.0 for k, v in enumerate(getattr(law.tracking, attr)) if k != 7)  # off by default


# ---- the damping measurement -----------------------------------------------------------------
def test_the_joints_damping_is_measured_as_packaged() -> None:
    from sim_backend.joint_damping import DampingSetup, measure_joint_damping

    air = CFG.hlc.airwalk
    found = measure_joint_damping(CFG, DampingSetup(stiffness=air.stiffness_n_m_rad,
                                                    damping=CFG.hlc.joints.damping_n_m_s,
                                                    coactivation=CFG.hlc.joints.coactivation_pct))
    by_name = {j.name: j for j in found}
    # the packaged values are this measurement's: deterministic on one machine, and to 0.01 on
    # any for the middle and rear legs. The front legs' small joints are not: their slope is
    # near 0, set by spring and inertia more than air, and chaotic at the last bit — K one ulp
    # higher moves L1.bc_alpha from 0.51 to 0.61 (0.74 at 1e-12), so another CPU's floating
    # point gives other values (measured; these were packaged on one such). Within 0.3 there.
    packaged = air.pneumatic_damping_n_m_s
    for joint, value in zip(found, packaged, strict=True):
        front = joint.name.startswith(("L1.", "R1."))
        assert joint.damping_n_m_s == pytest.approx(value, abs=0.3 if front else 0.0051), joint.name
    # a rear leg's two 1-1/2 in cylinders: an order of magnitude above a front leg's 3/4 in joints
    assert by_name["L3.bc_beta"].damping_n_m_s > 10 * by_name["L1.bc_alpha"].damping_n_m_s
    ctf = [by_name[f"L{k}.ctf"].damping_n_m_s for k in (1, 2, 3)]  # 2 x 1-1/16, 2 x 1-1/2 in, longer arm
    assert ctf[2] > 1.5 * ctf[1] > 1.5 * ctf[0]
    # with the first pass's feed-forward the big joints keep up with the ramp (what they are measured on)
    for name in ("L3.bc_beta", "R3.bc_beta", "L3.ctf", "L2.ctf"):
        assert 0.9 < by_name[name].tracking < 1.15
    assert all(j.damping_n_m_s >= 0.0 for j in found)


def test_without_feed_forward_the_rear_joints_trail_the_ramp() -> None:
    from sim_backend.joint_damping import measure_joint_damping

    one = {j.name: j for j in measure_joint_damping(CFG, passes=1)}
    assert one["L3.bc_beta"].tracking < 0.5  # the time constant B_p / K is about 0.9 s

