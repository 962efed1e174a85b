"""Positive load feedback in the LLC's joint law (seed 7.1.4): the robot's strain
calibration (`robot.strain`, shared with the simulator's gages), counts -> leg-frame force
(`llc.control.strain`), the spring law's `load_feedback` hook, PARAM_SET 0x0300 + j, off by
default bit for bit, and on the suspended virtual robot a foot pushed by the ground."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from config import ConfigError, load_config
from config.schema import DEFAULT_STRAIN_MATRIX
from llc.clock import VirtualClock
from llc.control.commanded import CommandedLaw
from llc.control.joint_law import FAULT_NUMERIC, MODE_POSITION, MODE_POSITION_FF, SpringLaw
from llc.control.strain import LegLoadFeedback, StrainCalibration, default_load_feedback
from llc.params import LlcParams
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from protocol import catalog as cat
from protocol.params import LOAD_FEEDBACK_BASE
from sim_backend.sensors import Sensors
from sim_backend.sim_hal import SimHal

CFG = load_config()
NAMES = [j.name for j in CFG.robot.joints]
L2_CTF = NAMES.index("L2.ctf")  # leg L2: strain channels 30, 31, 32
MID = 4095 / 2.0


def raw_with(strain: tuple[int, int, int] = (2048, 2048, 2048), leg_channels: int = 30) -> list[int]:
    raw = [2048] * CFG.robot.adc.channels
    raw[leg_channels:leg_channels + 3] = strain
    return raw


# ---- the calibration -------------------------------------------------------------------------
def test_the_simulators_gages_read_the_robots_calibration() -> None:
    assert CFG.robot.strain.matrix == DEFAULT_STRAIN_MATRIX and CFG.robot.strain.full_scale_n == 200.0
    assert CFG.sim.sensors.strain_matrix == CFG.robot.strain.matrix  # filled in from robot.strain
    s = Sensors.from_config(CFG)
    # bit for bit what the sensor model computed before the calibration moved to robot.strain
    assert np.array_equal(s.matrix, (MID / 200.0) * np.array(DEFAULT_STRAIN_MATRIX, dtype=float))
    cal = StrainCalibration.from_config(CFG)
    force = np.array([12.5, -7.0, 60.0])
    counts = s.strain_counts_exact(force)
    raw = [0] * 42
    for leg in range(6):
        a, b, c = CFG.robot.legs[leg].strain_channels
        raw[a], raw[b], raw[c] = (round(float(x)) for x in counts)
        mine = cal.force(leg, raw)
        sims = s.foot_force_from_strain(leg, (raw[a], raw[b], raw[c]))
        assert mine == pytest.approx(tuple(sims), abs=1e-12)
        assert mine == pytest.approx(tuple(force), abs=0.2)  # half-count rounding: < 0.11 N each


def test_changing_the_robots_calibration_moves_both_and_a_sim_override_miscalibrates() -> None:
    cfg = load_config(None, ["robot.strain.full_scale_n=300"])
    assert cfg.sim.sensors.strain_full_scale_n == 300.0
    s = Sensors.from_config(cfg)
    raw = [2048] * 42
    raw[24:27] = (round(float(x)) for x in s.strain_counts_exact(np.array([0.0, 0.0, 90.0])))
    assert StrainCalibration.from_config(cfg).force(0, raw)[2] == pytest.approx(90.0, abs=0.3)
    wrong = load_config(None, ["sim.sensors.strain_full_scale_n=220"])
    assert wrong.robot.strain.full_scale_n == 200.0  # the LLC still believes 200 N
    s = Sensors.from_config(wrong)
    raw[24:27] = (round(float(x)) for x in s.strain_counts_exact(np.array([0.0, 0.0, 100.0])))
    assert StrainCalibration.from_config(wrong).force(0, raw)[2] == pytest.approx(100.0 * 200 / 220, abs=0.3)


@pytest.mark.parametrize(
    ("override", "reason"),
    [
        ("robot.strain.matrix=[[1, 0, 0], [2, 0, 0], [0, 0, 1]]", "must be invertible"),
        ("robot.strain.matrix=[[1, 0, 0], [0, 1, 0]]", "3 rows"),
        ("robot.strain.full_scale_n=0.5", "full_scale_n must be"),
        ("robot.strain.gain=1", "unknown key"),
        ("sim.sensors.strain_full_scale_n=-3", "strain_full_scale_n must be"),
    ],
)
def test_strain_calibration_is_validated(override: str, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        load_config(None, [override])


# ---- defaults --------------------------------------------------------------------------------
def test_default_direction_is_the_legs_vertical_and_only_femur_joints_have_a_lever() -> None:
    defaults = default_load_feedback(CFG.robot)
    femur = {"L1.ctf": 0.11, "R1.ctf": 0.11, "L2.ctf": 0.13, "R2.ctf": 0.13, "L3.ctf": 0.16, "R3.ctf": 0.16}
    depth = {"1": (0.10, 0.14), "2": (0.10, 0.16), "3": (0.10, 0.19)}  # coxa, tibia
    for name, (direction, lever) in zip(NAMES, defaults, strict=True):
        assert direction == (0.0, 0.0, 1.0)
        if name in femur:
            coxa, tibia = depth[name[1]]
            femur_m = femur[name]
            reach = math.sqrt(femur_m**2 - (coxa + tibia - 0.20) ** 2)  # femur's horizontal extent
            assert lever == pytest.approx(-reach, abs=1e-12), name
        else:
            assert lever == 0.0, name
    law = CommandedLaw.from_config(CFG)
    hook = law.spring.load_feedback
    assert isinstance(hook, LegLoadFeedback)
    assert all(hook.gain(j) == 0.0 for j in range(24))  # off for every joint


# ---- the hook, by hand -------------------------------------------------------------------------
def test_feedback_torque_by_hand() -> None:
    law = CommandedLaw.from_config(CFG)
    hook = law.spring.load_feedback
    assert isinstance(hook, LegLoadFeedback)
    hook.set_gain(L2_CTF, 0.5)
    # L2's gages read IPF 2458, IPT 2232, OPT 2109: counts - mid = (410.5, 184.5, 61.5); with
    # C = (2047.5 / 200) M = 10.2375 M: 0.3 fx + fz = 40.0977, 0.8 fx + 0.45 fz = 18.0220, so
    # fx = (18.0220 - 0.45 x 40.0977) / 0.665 = -0.0330 N, fz = 40.1076 N (fy = -0.0055 N).
    raw = raw_with((2458, 2232, 2109))
    fx, fy, fz = hook.calibration.force(2, raw)
    assert (fx, fy, fz) == pytest.approx((-0.03305, -0.00551, 40.1076), abs=2e-4)
    # lever: the L2 foot's horizontal distance from the CTF axis at the standing pose,
    # femur 0.13 m at elevation asin(0.06 / 0.13) = 27.49 deg: 0.13 cos(27.49 deg) = 0.11533 m.
    # tau = G_f k (F . z) = 0.5 x (-0.11533) x 40.1076 = -2.3127 N m (first sample seeds the
    # low-pass: no filtering yet). Stiffness and damping 0: the law's torque is the feedback.
    law.publish_position([MODE_POSITION if j == L2_CTF else 0 for j in range(24)], [0.9] * 24,
                         [(0.0, 0.0, 0.0)] * 24)
    law.duty(L2_CTF, 0, 0, raw)
    assert law.spring.torque[L2_CTF] == pytest.approx(-2.3127, abs=1e-4)
    # the next period's load drops to 0 N: the 5 ms low-pass at 80 Hz keeps exp(-12.5/5) of it
    law.duty(L2_CTF, 100, 1, raw_with((2048, 2048, 2048)))
    fz0 = hook.calibration.force(2, raw_with((2048, 2048, 2048)))[2]
    expected = 0.5 * -0.1153256 * (fz0 + (40.1076 - fz0) * math.exp(-2.5))
    assert law.spring.torque[L2_CTF] == pytest.approx(expected, abs=1e-4)


def test_feedback_adds_to_the_spring_in_both_position_modes() -> None:
    for mode in (MODE_POSITION, MODE_POSITION_FF):
        torques = []
        for gain in (0.0, 1.0):
            law = CommandedLaw.from_config(CFG)
            hook = law.spring.load_feedback
            assert isinstance(hook, LegLoadFeedback)
            hook.set_gain(L2_CTF, gain)
            law.publish_position([mode if j == L2_CTF else 0 for j in range(24)], [0.9] * 24,
                                 [(10.0, 0.0, 0.0)] * 24)
            law.step_background(raw_with((2458, 2232, 2109)))
            law.duty(L2_CTF, 0, 0, raw_with((2458, 2232, 2109)))
            torques.append(law.spring.torque[L2_CTF])
        assert torques[1] - torques[0] == pytest.approx(-0.1153256 * 40.1076, abs=1e-4), mode


def test_an_unusable_feedback_torque_faults_the_joint_and_drives_nothing() -> None:
    for bad in (math.nan, math.inf, -math.inf):
        spring = SpringLaw.from_config(CFG, lambda j, q: 0.03, 689_476.0)
        spring.load_feedback = lambda joint, raw, bad=bad: bad
        spring.publish(L2_CTF, MODE_POSITION, q_set=0.9, stiffness=10.0)
        assert spring.duty(L2_CTF, 0, 0, raw_with()) is None
        assert spring.faults[L2_CTF] == FAULT_NUMERIC
    # a reading the filter refuses (cannot come from integer counts) gives NaN, so the same fault
    law = CommandedLaw.from_config(CFG)
    hook = law.spring.load_feedback
    assert isinstance(hook, LegLoadFeedback)
    hook.set_gain(L2_CTF, 0.5)
    law.publish_position([MODE_POSITION if j == L2_CTF else 0 for j in range(24)], [0.9] * 24,
                         [(10.0, 0.0, 0.0)] * 24)
    raw: list[float] = list(raw_with())
    raw[30] = math.nan
    assert law.duty(L2_CTF, 0, 0, raw) is None  # type: ignore[arg-type]
    assert law.spring.faults[L2_CTF] == FAULT_NUMERIC


# ---- off by default: bit for bit -----------------------------------------------------------------
def test_off_is_bit_identical_to_the_law_without_the_hook() -> None:
    rng = random.Random(6)
    with_hook = CommandedLaw.from_config(CFG)
    without = CommandedLaw.from_config(CFG)
    assert with_hook.spring.load_feedback is not None
    without.spring.load_feedback = None
    hook = with_hook.spring.load_feedback
    assert isinstance(hook, LegLoadFeedback)
    hook.set_gain(L2_CTF, 0.7)
    hook.set_gain(L2_CTF, 0.0)  # on and off again: off is off
    modes = [MODE_POSITION_FF if j % 2 else MODE_POSITION for j in range(24)]
    setpoints = [(j.min_rad + j.max_rad) / 2 for j in CFG.robot.joints]
    gains = [(8.0, 0.3, 0.2)] * 24
    for law in (with_hook, without):
        law.publish_position(modes, setpoints, gains)
    raw = [2048] * 42
    for period in range(60):
        for ch in range(42):  # pots wander (within the jump limit), the gages anywhere
            wander = min(4000, max(100, raw[ch] + rng.randint(-60, 60)))
            raw[ch] = rng.randint(1, 4094) if ch >= 24 else wander
        for law in (with_hook, without):
            law.step_background(raw)
        for j in range(24):
            a = with_hook.duty(j, period * 100, period, raw)
            b = without.duty(j, period * 100, period, raw)
            assert repr(a) == repr(b), (period, j)
            ta, tb = with_hook.spring.torque[j], without.spring.torque[j]
            assert ta == tb and math.copysign(1.0, ta) == math.copysign(1.0, tb), (period, j)
    assert not any(with_hook.spring.faults)


# ---- PARAM_SET 0x0300 + j ------------------------------------------------------------------------
def test_param_set_switches_the_gain_and_refuses_more_than_one_and_nan() -> None:
    law = CommandedLaw.from_config(CFG)
    changes: list[tuple[str, float, float]] = []
    params = LlcParams(law, NAMES, on_change=lambda n, o, v: changes.append((n, o, v)))
    pid = LOAD_FEEDBACK_BASE + L2_CTF
    assert pid == 0x030C

    def get(param_id: int) -> cat.ParamValue:
        return params.get(cat.ParamGet(txn=2, param_id=param_id))

    assert get(pid).value == 0.0 and get(pid).status == cat.STATUS_OK  # off by default
    assert params.set(cat.ParamSet(txn=1, param_id=pid, value=0.5)).status == cat.STATUS_OK
    assert get(pid).value == 0.5
    assert changes == [("L2.ctf.load_feedback", 0.0, 0.5)]
    for bad in (1.5, 1.0000001, -0.1, math.nan, math.inf):
        assert params.set(cat.ParamSet(txn=1, param_id=pid, value=bad)).status == cat.STATUS_OUT_OF_RANGE
    assert get(pid).value == 0.5 and len(changes) == 1  # nothing changed
    assert params.set(cat.ParamSet(txn=1, param_id=pid, value=1.0)).status == cat.STATUS_OK  # G_f = 1 allowed
    assert params.set(cat.ParamSet(txn=1, param_id=LOAD_FEEDBACK_BASE + 24, value=0.5)).status == \
        cat.STATUS_UNKNOWN_PARAM
    hook = law.spring.load_feedback
    assert isinstance(hook, LegLoadFeedback) and hook.gain(L2_CTF) == 1.0
    with pytest.raises(ValueError, match=r"0\.\.1"):
        hook.set_gain(L2_CTF, 2.0)


# ---- on the suspended virtual robot ---------------------------------------------------------------
def _pushed_front_foot(gain: float, seconds: float = 1.0) -> tuple[float, float, float]:
    """The body suspended, a terrain step under the front feet 7.5 mm above the feet's lowest
    points (the foot centre hangs 0.20 m below the shoulder at 0.40 m, the foot radius 12.5 mm),
    so the ground pushes L1's foot up the leg. Every joint held at its standing angle (K 10 N
    m/rad, B 0.5 N m s/rad, 30 % coactivation; L1.ctf K 20), L1.ctf with load feedback gain
    `gain`. Means over the last half second: (L1.ctf's law torque N m, its deflection rad (+:
    femur pushed up), L1's true foot force up the leg N)."""
    cfg = load_config(None, ["sim.suspended=true", "sim.terrain_steps=[[0.15, 0.195]]"])
    hal = SimHal(cfg)
    law = SpringLaw.from_config(cfg, hal.pneumatics.transmissions.moment_arm_at, cfg.sim.pneumatics.supply_pa)
    hook = LegLoadFeedback.from_config(cfg)
    law.load_feedback = hook
    k = NAMES.index("L1.ctf")
    hook.set_gain(k, gain)
    scheduler = TickScheduler.from_config(cfg, law)
    clock = VirtualClock(cfg.llc.tick_hz)
    loop = TickLoop(scheduler, hal, clock)
    hal.open(clock)
    q0 = hal.q.copy()
    for j in range(len(NAMES)):
        law.publish(j, MODE_POSITION, q_set=float(q0[j]), stiffness=20.0 if j == k else 10.0,
                    damping=0.5, coactivation=30.0)
    clock.start()
    rows = []
    try:
        periods = round(seconds * cfg.llc.pwm_hz)
        for p in range(periods):
            loop.run(scheduler.n, consume=lambda rec: None)
            if p >= periods // 2:
                rows.append((law.torque[k], float(hal.q[k] - q0[k]),
                             float(hal.mechanics.leg_frame_forces()[0][2])))
    finally:
        hal.close()
    assert not any(law.faults), law.faults
    n = len(rows)
    return (sum(r[0] for r in rows) / n, sum(r[1] for r in rows) / n, sum(r[2] for r in rows) / n)


def test_a_pushed_foot_with_positive_load_feedback_pushes_back_harder() -> None:
    # Seed 7.1.4: the sensed load, fed back positively, augments the actuator's force along the
    # load. The ground pushes L1's foot up the leg (fz > 0) and the femur up (it yields); the
    # CTF holds it with femur-down torque (negative). With G_f = 0.5 the feedback adds
    # 0.5 x (-0.1025 m) x fz: more femur-down torque, and the foot presses harder into the
    # ground (pushes back more). The ground is all but rigid, so the femur cannot yield less
    # than it does already by a measurable amount; it must not yield more.
    tau0, dq0, fz0 = _pushed_front_foot(0.0)
    tau1, dq1, fz1 = _pushed_front_foot(0.5)
    assert fz0 > 5.0 and dq0 > 0.01 and tau0 < -0.5  # loaded, pushed up, holding down
    assert tau1 - tau0 == pytest.approx(0.5 * -0.10247 * fz1, rel=0.25)  # the feedback's share
    assert tau1 < tau0 - 0.4  # more femur-down torque
    assert fz1 > fz0 + 1.5  # pushes back more (9.96 -> 12.7 N measured)
    assert dq1 <= dq0 + 1e-3  # and yields no more
