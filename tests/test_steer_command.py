"""Steering's functional core: the velocity command's limiter (clamped, refused, ramped, timed
out), the strides and arc strokes of a command, the posture target that integrates it, and the
plans' pilots. No simulation here (tests/test_steer_scenarios.py runs the scenarios)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from config.errors import ConfigError
from hlc.behaviours import GaitBehaviour
from hlc.command import STOP, CommandLimiter, VelocityCommand
from hlc.gait.steering import strides_for, through
from hlc.gait.trajectory import StepFrame, arc_point, foot_position, swing_point
from hlc.missions import Mission, Straight, Turn
from hlc.posture.estimate import BodyEstimate, reference_footholds
from hlc.posture.moving_target import LEAD_S, MovingTarget
from hlc.posture.virtual_model import wrap
from kinematics.legs import LegKinematics

CFG = load_config()
LIMITS = CFG.hlc.command
GAIT = CFG.hlc.gait
REF = reference_footholds(LegKinematics(CFG.robot))
FOOTHOLDS = [(float(x), float(y)) for x, y in REF]
CENTRES = [(x, y, -0.20) for x, y in FOOTHOLDS]
DT = 1.0 / 80.0
SETTINGS = settings(max_examples=60, deadline=None)

anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
plausible = st.floats(-1.0, 1.0)
commands = st.builds(VelocityCommand, st.one_of(plausible, anything), st.one_of(plausible, anything),
                     st.one_of(plausible, anything))
within = st.builds(VelocityCommand, st.floats(-0.12, 0.12), st.floats(-0.06, 0.06), st.floats(-0.35, 0.35))


def admissible(c: VelocityCommand) -> bool:
    eps = 1e-12
    return (abs(c.vx) <= LIMITS.max_forward_m_s + eps and abs(c.vy) <= LIMITS.max_sideways_m_s + eps
            and abs(c.yaw_rate) <= LIMITS.max_yaw_rate_rad_s + eps
            and c.fastest_foot(FOOTHOLDS) <= LIMITS.max_foot_speed_m_s + eps)


# ---- the limiter -------------------------------------------------------------------------------
@SETTINGS
@given(st.lists(st.tuples(commands, st.floats(0.0, 0.2)), min_size=1, max_size=40))
def test_the_output_stays_within_the_limits_and_moves_no_faster_than_the_ramp(
        steps: list[tuple[VelocityCommand, float]]) -> None:
    limiter = CommandLimiter(LIMITS, FOOTHOLDS)
    t = 0.0
    last = limiter.output(t)
    refused = 0
    for command, dt in steps:
        t += dt
        refused += not command.finite()
        assert limiter.submit(command, t) == command.finite()
        out = limiter.output(t)
        assert out.finite() and admissible(out)
        assert abs(out.vx - last.vx) <= LIMITS.max_accel_m_s2 * dt + 1e-12
        assert abs(out.vy - last.vy) <= LIMITS.max_accel_m_s2 * dt + 1e-12
        assert abs(out.yaw_rate - last.yaw_rate) <= LIMITS.max_yaw_accel_rad_s2 * dt + 1e-12
        last = out
    assert limiter.refused == refused


@SETTINGS
@given(commands)
def test_an_out_of_range_command_is_clamped_and_counted_a_non_finite_one_refused(
        command: VelocityCommand) -> None:
    limiter = CommandLimiter(LIMITS, FOOTHOLDS)
    good = VelocityCommand(0.05, 0.0, 0.1)
    limiter.submit(good, 0.0)
    taken = limiter.submit(command, 0.1)
    if not command.finite():
        assert not taken and limiter.refused == 1 and limiter.target == good
        return
    assert taken and admissible(limiter.target)
    assert limiter.clamped == (0 if admissible(command) else 1)
    if admissible(command):
        assert limiter.target == command


@SETTINGS
@given(within, within)
def test_the_ramp_is_a_straight_line_that_arrives_exactly(start: VelocityCommand,
                                                          goal: VelocityCommand) -> None:
    """From one admissible command to another along the line between them (the command's shape
    kept), at the pace of the axis furthest to go, then exactly the goal, held."""
    limiter = CommandLimiter(LIMITS, FOOTHOLDS, initial=start)
    a_start = limiter.current
    a = np.array([a_start.vx, a_start.vy, a_start.yaw_rate])
    g_adm = limiter.admissible(goal)
    g = np.array([g_adm.vx, g_adm.vy, g_adm.yaw_rate])
    need = max(abs(g[0] - a[0]) / LIMITS.max_accel_m_s2, abs(g[1] - a[1]) / LIMITS.max_accel_m_s2,
               abs(g[2] - a[2]) / LIMITS.max_yaw_accel_rad_s2)
    limiter.output(0.0)
    for k in range(1, 400):
        t = k * DT
        limiter.submit(goal, t)
        out = limiter.output(t)
        p = np.array([out.vx, out.vy, out.yaw_rate])
        d = g - a
        j = int(np.argmax(np.abs(d)))
        if d[j] != 0.0:  # on the segment from a to g
            along = float((p[j] - a[j]) / d[j])
            assert 0.0 <= along <= 1.0 and np.allclose(p, a + along * d, atol=1e-12)
        if t >= need + DT:
            assert out == g_adm
    assert limiter.clamped == (0 if admissible(goal) else 399)


def test_time_that_goes_backwards_is_refused_and_silence_ramps_to_a_stop() -> None:
    limiter = CommandLimiter(LIMITS, FOOTHOLDS)
    assert limiter.submit(VelocityCommand(0.08), 1.0)
    assert not limiter.submit(VelocityCommand(0.1), 0.5)
    assert not limiter.submit(VelocityCommand(0.1), math.nan)
    assert limiter.refused == 2 and limiter.target == VelocityCommand(0.08)
    for k in range(161):  # 2 s of the same command: at it after 1.6 s (0.08 m/s at 0.05 m/s^2)
        limiter.submit(VelocityCommand(0.08), 1.0 + k * DT)
        limiter.output(1.0 + k * DT)
    assert limiter.current == VelocityCommand(0.08) and limiter.timeouts == 0
    # nothing new for longer than the timeout: the target is a stop, counted once
    for k in range(1, 400):
        limiter.output(3.0 + k * DT)
    assert limiter.current == STOP and limiter.timeouts == 1


def test_the_limits_are_config_and_unknown_keys_are_refused() -> None:
    assert load_config(None, ["hlc.command.max_yaw_rate_rad_s=0.2"]).hlc.command.max_yaw_rate_rad_s == 0.2
    with pytest.raises(ConfigError, match=r"hlc\.command\.bogus"):
        load_config(None, ["hlc.command.bogus=1"])
    with pytest.raises(ConfigError, match="max_accel"):
        load_config(None, ["hlc.command.max_accel_m_s2=-1"])
    with pytest.raises(ConfigError, match=r"hlc\.steer\.bogus"):
        load_config(None, ["hlc.steer.bogus=1"])


# ---- strides and strokes -----------------------------------------------------------------------
def test_a_straight_command_s_strides_are_the_walk_s_frames_to_the_bit() -> None:
    """The walk's gait before steering stepped on these frames; the walk stays as it was."""
    strides = strides_for(VelocityCommand(0.08), CENTRES, GAIT, LIMITS)
    assert strides.frames == tuple(StepFrame(c, GAIT.stance_length_m, GAIT.lift_height_m) for c in CENTRES)
    assert strides.stance_speed == 0.08 and all(f.straight for f in strides.frames)


def rigid_path(c: tuple[float, float], command: VelocityCommand, tau: float, n: int = 4000) -> np.ndarray:
    """Where ground point `c` (body frame at time 0) is in the body frame after `tau` s of the body
    moving at `command`: the body's pose integrated in small steps, the point taken into it."""
    x = y = psi = 0.0
    h = tau / n
    for _ in range(n):  # midpoint rule on the body's pose
        mid = psi + 0.5 * h * command.yaw_rate
        x += h * (math.cos(mid) * command.vx - math.sin(mid) * command.vy)
        y += h * (math.sin(mid) * command.vx + math.cos(mid) * command.vy)
        psi += h * command.yaw_rate
    dx, dy = c[0] - x, c[1] - y
    return np.array((math.cos(psi) * dx + math.sin(psi) * dy, -math.sin(psi) * dx + math.cos(psi) * dy))


@settings(max_examples=25, deadline=None)
@given(within.filter(lambda c: c.fastest_foot(FOOTHOLDS) > 1e-3), st.floats(0.0, 1.0), st.integers(0, 5))
def test_a_stance_foot_moves_as_the_ground_under_a_body_moving_at_the_command(
        command: VelocityCommand, s: float, leg: int) -> None:
    """Each stroke is the body-frame path of the ground point at its foothold: from s = 0.5 to
    s the body moves for (0.5 - s) / rate seconds (turning in place and curves alike)."""
    strides = strides_for(command, CENTRES, GAIT, LIMITS)
    frame = strides.frames[leg]
    tau = (0.5 - s) / strides.rate
    want = rigid_path(FOOTHOLDS[leg], command, tau)
    got = np.array(arc_point(frame, s)[:2])
    assert np.allclose(got, want, atol=2e-6), (got, want)
    # and its velocity at the foothold: minus the body's there, v + omega x r
    ux, uy = command.foot_velocity(*FOOTHOLDS[leg])
    assert np.allclose(-frame.direction(0.5)[:2] * strides.rate, (-ux, -uy), atol=1e-12)
    # re-anchored where the foot is, the stroke goes on along the same path
    here = arc_point(frame, s)
    later = through(here, s, strides, frame)
    assert np.allclose(arc_point(later, s - 0.1), arc_point(frame, s - 0.1), atol=1e-9)


def test_strides_shorten_below_the_full_stride_speed_and_a_stop_has_none() -> None:
    slow = strides_for(VelocityCommand(0.02), CENTRES, GAIT, LIMITS)
    assert slow.frames[0].stance_length_m == pytest.approx(LIMITS.min_stride_fraction * GAIT.stance_length_m)
    mid = strides_for(VelocityCommand(0.06), CENTRES, GAIT, LIMITS)
    assert mid.frames[0].stance_length_m == pytest.approx(GAIT.stance_length_m * 0.06 / 0.08)
    stop = strides_for(STOP, CENTRES, GAIT, LIMITS, previous=mid)
    assert stop.rate == 0.0 and all(f.stance_length_m == 0.0 for f in stop.frames)
    assert all(stop.aep(i) == CENTRES[i] for i in range(6))  # a swing lands on its foothold


def test_an_arc_s_swing_runs_the_chord_from_lift_off_to_the_aep() -> None:
    frame = strides_for(VelocityCommand(yaw_rate=0.25), CENTRES, GAIT, LIMITS).frames[0]
    start, end = frame.point(0.1), frame.point(1.0)
    p, _ = swing_point(frame, 0.1, 0.5, 0.5)
    assert np.allclose(p[:2], 0.5 * (start[:2] + end[:2]))  # half-way, in plan
    assert p[2] == pytest.approx(start[2] + frame.lift_height_m)  # at the apex


# ---- the posture target ------------------------------------------------------------------------
finite = st.floats(-0.5, 0.5)


@SETTINGS
@given(st.lists(st.tuples(finite, finite, st.floats(-0.2, 0.2)), min_size=1, max_size=30))
def test_a_straight_walk_s_target_is_the_walk_s_bunny_to_the_bit(
        estimates: list[tuple[float, float, float]]) -> None:
    """The walk's target before steering: x = est.x + the lead (+-2 cm) on x0 + travel, y = y0,
    yaw = 0, vx = the speed."""
    target = MovingTarget()
    cruise = VelocityCommand(0.08)
    x0 = None
    travel = 0.0
    for k, (x, y, yaw) in enumerate(estimates):
        dt = 0.0 if k == 0 else DT
        est = BodyEstimate(x, y, 0.2, 0.0, 0.0, yaw)
        got = target.step(cruise, False, dt, est, 0.2)
        if dt > 0.0:
            travel += 0.08 * dt
        if x0 is None:
            x0 = (x, y)
        ahead = min(max(x0[0] + travel - x, -0.02), 0.02)
        want = (x + ahead, x0[1] + 0.0, 0.0, 0.08, 0.0, 0.0)
        assert (got.x, got.y, got.yaw, got.vx, got.vy, got.yaw_rate) == want


def test_the_heading_target_leads_a_turn_by_its_lead_time_and_stops_on_the_body() -> None:
    limiter = CommandLimiter(LIMITS, FOOTHOLDS)
    target = MovingTarget()
    yaw = 0.0
    last_rate = 0.0
    for k in range(800):  # 10 s: turn at 0.25 rad/s for 6 s, the body at 80 % of it, then stop
        t = k * DT
        limiter.submit(VelocityCommand(yaw_rate=0.25 if t < 6.0 else 0.0), t)
        command = limiter.output(t)
        yaw += 0.8 * command.yaw_rate * DT
        got = target.step(command, command.yaw_rate != last_rate, DT, BodyEstimate(0, 0, 0.2, 0, 0, yaw), 0.2)
        last_rate = command.yaw_rate
        assert -1e-12 <= wrap(got.yaw - yaw) <= LEAD_S * command.yaw_rate + 1e-12
    assert command == STOP and abs(wrap(got.yaw - yaw)) < 0.01  # stopped with the body, not a lead ahead


# ---- the pilots --------------------------------------------------------------------------------
def test_a_mission_turns_towards_its_goal_and_walks_its_side_from_the_goal_pose() -> None:
    steer = CFG.hlc.steer
    mission = Mission(steer, (Turn(math.pi / 2), Straight(1.0)))
    c = mission.command(0.0, BodyEstimate(0.0, 0.0, 0.2, 0, 0, 0.0))
    assert c == VelocityCommand(yaw_rate=steer.turn_rate_rad_s) and mission.segment == "turn +90"
    # within the tolerance the turn is done; the side runs along the goal heading (+y), from the
    # goal pose (x 0), so a body 5 cm off to +x is steered back: -x in the world is +y in the body
    c = mission.command(1.0, BodyEstimate(0.05, 0.0, 0.2, 0, 0, math.pi / 2 - 0.01))
    assert mission.segment == "straight 1 m" and c.vx == pytest.approx(steer.walk_speed_m_s, rel=0.01)
    assert c.vy > 0.0 and c.yaw_rate > 0.0
    c = mission.command(2.0, BodyEstimate(0.0, 0.995, 0.2, 0, 0, math.pi / 2))
    assert c == STOP and mission.segment == "done" and mission.ended_at == [1.0, 2.0]


def test_a_gait_without_a_pilot_starts_at_its_speed_and_one_with_a_pilot_ramps_from_rest() -> None:
    cruise = GaitBehaviour(REF, GAIT, 0.08, posture=True)
    assert cruise.command == VelocityCommand(0.08) and cruise.log_fields() == {}
    steered = GaitBehaviour(REF, GAIT, 0.08, posture=True, pilot=Mission(CFG.hlc.steer, (Turn(1.0),)))
    est = BodyEstimate(0.0, 0.0, 0.2, 0, 0, 0.0)
    last = None
    for k in range(200):
        plan = steered.plan(k * DT, est)
        if last is not None:  # the set-points move continuously (a swing at most 11 mm a period)
            assert float(np.max(np.linalg.norm(plan.feet - last, axis=1))) < 0.02
        last = plan.feet
        assert abs(steered.command.yaw_rate) <= LIMITS.max_yaw_accel_rad_s2 * k * DT + 1e-12
    assert steered.command.yaw_rate == pytest.approx(CFG.hlc.steer.turn_rate_rad_s)
    assert any(not s for s in plan.stance) and plan.target.yaw_rate > 0.0
    assert foot_position  # the stance feet's set-points are the frames' (tests/test_gait.py holds those)
