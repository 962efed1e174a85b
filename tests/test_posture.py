"""Posture control (hlc/posture/, seed chapter 3): estimate, virtual model, force distribution."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog  # type: ignore[import-untyped]

from config import ConfigError, load_config
from config.schema import PostureConfig
from hlc.posture.distribution import active_set_qp, center_of_pressure, distribute, distribute_load
from hlc.posture.estimate import (
    BodyEstimator,
    estimate_from_feet,
    heading_rotation,
    reference_footholds,
    standing_angles,
)
from hlc.posture.foot_forces import PostureController
from hlc.posture.virtual_model import Target, VirtualModel
from kinematics.legs import LegKinematics

CFG = load_config()
KIN = LegKinematics(CFG.robot)
Q0 = np.array(standing_angles(KIN))
FEET0 = KIN.foot_positions(Q0)  # standing pose, body frame (all z = -0.20)
JACS0 = list(KIN.jacobians(Q0))
REF = reference_footholds(KIN)
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _close(a: float, b: float, scale: float, rel: float = 1e-9) -> bool:
    return abs(a - b) <= rel * max(scale, 1.0)


def _reachable(xy: np.ndarray, cop: tuple[float, float], upper: np.ndarray) -> bool:
    """Independent oracle (an LP): is there 0 <= n <= upper, sum n = 1, sum n p = cop?"""
    a = np.vstack([np.ones(len(xy)), xy.T])
    bounds = list(zip([0.0] * len(xy), upper, strict=True))
    res = linprog(np.zeros(len(xy)), A_eq=a, b_eq=[1.0, *cop], bounds=bounds, method="highs")
    return bool(res.status == 0)


@st.composite
def problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random stance set (3..6 legs), plausible feet near the standing footholds, F and M."""
    d = draw(st.integers(3, 6))
    legs = sorted(draw(st.permutations(range(6)))[:d])
    weights = np.zeros(6)
    weights[legs] = 1.0
    jitter = np.array(draw(st.lists(st.floats(-0.06, 0.06), min_size=18, max_size=18))).reshape(6, 3)
    feet = FEET0 + jitter * np.array((1.0, 1.0, 0.5))
    force = np.array((draw(st.floats(-60, 60)), draw(st.floats(-60, 60)), draw(st.floats(20, 400))))
    moment = np.array((draw(st.floats(-25, 25)), draw(st.floats(-25, 25)), draw(st.floats(-25, 25))))
    return feet, weights, force, moment


# ---- force distribution ---------------------------------------------------------------------

@SETTINGS
@given(problems())
def test_distribution_reproduces_force_and_yaw_moment(problem: tuple[np.ndarray, ...]) -> None:
    feet, weights, force, moment = problem
    dist = distribute(feet, weights, force, moment, JACS0, min_fz=1.0, max_fz=1e4)
    f = dist.forces
    scale = float(np.abs(force).max())
    total = f.sum(axis=0)
    for k in range(3):
        assert _close(total[k], force[k], scale), (k, total, force)
    mz = float((feet[:, 0] * f[:, 1] - feet[:, 1] * f[:, 0]).sum())
    if (dist.n > 1e-9).sum() >= 2:  # always when feasible: one loaded foot cannot choose M_z
        assert _close(mz, moment[2], scale), (mz, moment[2])
    else:
        assert not dist.feasible
    # n within [0, 1], summing to 1, zero off stance
    assert (dist.n >= 0.0).all() and (dist.n <= 1.0).all()
    assert math.isclose(dist.n.sum(), 1.0, abs_tol=1e-12)
    assert (dist.n[weights == 0] == 0).all() and (f[weights == 0] == 0).all()
    # the centre of pressure of Eq. (16): realised exactly whenever it is reachable
    stance = weights > 0
    z = float(feet[stance, 2].mean())
    cop = center_of_pressure(force, moment, z)
    assert dist.cop_desired == pytest.approx(cop, abs=1e-12)
    reachable = _reachable(feet[stance, :2], cop, np.ones(int(stance.sum())))
    if dist.feasible:
        realised = (float(dist.n @ feet[:, 0]), float(dist.n @ feet[:, 1]))
        assert realised[0] == pytest.approx(cop[0], abs=1e-9)
        assert realised[1] == pytest.approx(cop[1], abs=1e-9)
    else:
        assert not reachable or _margin_small(feet[stance, :2], cop)


def _margin_small(xy: np.ndarray, cop: tuple[float, float]) -> bool:
    """The COP within 1e-7 m of the support polygon's boundary (the LP and we may disagree)."""
    for dx, dy in ((1e-7, 0), (-1e-7, 0), (0, 1e-7), (0, -1e-7)):
        if not _reachable(xy, (cop[0] + dx, cop[1] + dy), np.ones(len(xy))):
            return True
    return False


@SETTINGS
@given(problems())
def test_active_set_matches_enumeration_of_active_sets(problem: tuple[np.ndarray, ...]) -> None:
    """Exactness: the active-set answer is the best feasible KKT point over ALL active sets."""
    feet, weights, force, _ = problem
    stance = np.flatnonzero(weights > 0)
    xy = feet[stance, :2]
    d = len(stance)
    # a reachable COP: a random convex combination of the stance feet
    mix = np.abs(np.sin(np.arange(1, d + 1) * (1.0 + abs(float(force[0])))))
    mix /= mix.sum()
    cop = (float(mix @ xy[:, 0]), float(mix @ xy[:, 1]))
    a = np.vstack([np.ones(d), xy.T])
    b = np.array([1.0, *cop])
    n_star = np.full(d, 1.0 / d)
    res = active_set_qp(np.eye(d), -n_star, a, b, np.zeros(d), np.ones(d), mix)
    assert res.converged
    assert np.allclose(a @ res.x, b, atol=1e-12)
    assert (res.x >= 0).all() and (res.x <= 1).all()
    best = math.inf
    for k in range(1, d + 1):
        for free in itertools.combinations(range(d), k):
            af = a[:, free]
            sol = np.linalg.lstsq(af, b - af @ n_star[list(free)], rcond=None)[0]
            x = np.zeros(d)
            x[list(free)] = n_star[list(free)] + sol  # min |x_F - n*_F| on the affine set
            if np.allclose(a @ x, b, atol=1e-10) and (x >= -1e-12).all():
                best = min(best, 0.5 * float(((x - n_star) ** 2).sum()))
    e = 0.5 * float(((res.x - n_star) ** 2).sum())
    assert e <= best * (1 + 1e-9) + 1e-12  # equal to rounding (the KKT solves differ)


@pytest.mark.parametrize("legs", [(0, 1, 2, 3, 4, 5), (0, 3, 4), (1, 2, 5), (0, 1, 4, 5), (0, 1, 2, 3, 5)])
def test_unreachable_cop_converges_on_the_support_polygons_edge(legs: tuple[int, ...]) -> None:
    """A COP beyond the support polygon, all round it: phase 1 lands on an edge (two legs
    loaded, three equality rows: degenerate, the multipliers not unique) and the main solve
    must still stop at the optimum in a few iterations, not cycle to `max_iter` (it did in 23
    of 398 solves of a 10 s walk)."""
    xy = FEET0[list(legs), :2]
    d = len(legs)
    centre = xy.mean(axis=0)
    for angle, radius in itertools.product(np.linspace(0.0, 2.0 * math.pi, 72, endpoint=False), (0.3, 2.0)):
        cop = (float(centre[0] + radius * math.cos(angle)), float(centre[1] + radius * math.sin(angle)))
        n_star = np.full(d, 1.0 / d)
        load = distribute_load(xy, cop, n_star, np.ones(d))
        assert not load.feasible
        # a few iterations per leg (at most 5 d + 1 seen over 720 directions and three radii),
        # where a cycling solve runs to max_iter = 100 alone
        assert load.converged and load.iterations <= 6 * d, (angle, load)
        assert (load.n >= 0.0).all() and math.isclose(float(load.n.sum()), 1.0, abs_tol=1e-12)
        # the achieved COP is where phase 1 put it, on the polygon's boundary
        assert np.allclose(xy.T @ load.n, load.cop, atol=1e-12)
        assert not _reachable(xy, (2.0 * load.cop[0] - centre[0], 2.0 * load.cop[1] - centre[1]), np.ones(d))


def test_level_feet_reproduce_all_six_components() -> None:
    """Feet at one height and a reachable COP: F and M are met in full (Eq. 16 is exact)."""
    feet = FEET0.copy()
    force, moment = np.array((12.0, -7.0, 140.0)), np.array((3.0, -4.0, 2.5))
    for legs in ((0, 1, 2, 3, 4, 5), (0, 3, 4), (1, 2, 5), (0, 1, 4, 5)):
        w = np.zeros(6)
        w[list(legs)] = 1.0
        dist = distribute(feet, w, force, moment, JACS0)
        f = dist.forces
        assert dist.feasible
        assert np.allclose(f.sum(axis=0), force, rtol=1e-12, atol=1e-9)
        assert np.allclose(np.cross(feet, f).sum(axis=0), moment, rtol=1e-12, atol=1e-9)


def test_unreachable_cop_is_projected_and_force_still_met() -> None:
    w = np.array((1.0, 0.0, 0.0, 1.0, 1.0, 0.0))  # tripod L1 R2 L3
    force, moment = np.array((0.0, 0.0, 133.0)), np.array((-80.0, 0.0, 1.0))  # COP far right
    dist = distribute(FEET0, w, force, moment, JACS0)
    assert not dist.feasible
    assert np.allclose(dist.forces.sum(axis=0), force, rtol=1e-12)
    assert (dist.n >= 0).all() and math.isclose(dist.n.sum(), 1.0)
    assert dist.cop[1] > dist.cop_desired[1]  # pulled back towards the support triangle


def test_push_targets_minimise_joint_torque() -> None:
    dist = distribute(FEET0, np.ones(6), np.array((0.0, 0.0, 133.0)), np.zeros(3), JACS0)
    for leg, jac in enumerate(JACS0):
        def torque(c: np.ndarray, jac: np.ndarray = jac) -> float:
            return float(np.linalg.norm(jac.T @ np.array((c[0], c[1], 1.0))))
        best = torque(dist.c_star[leg])
        for dx, dy in ((1e-3, 0), (-1e-3, 0), (0, 1e-3), (0, -1e-3)):
            assert torque(dist.c_star[leg] + (dx, dy)) >= best - 1e-12
    # standing straight with no horizontal demand: c = c* (E_c's constraints already met)
    assert np.allclose(dist.c, dist.c_star, atol=1e-9)
    assert (dist.c_star[0::2, 1] < 0).all() and (dist.c_star[1::2, 1] > 0).all()  # feet pushed outward


# ---- merging into / out of stance -------------------------------------------------------------

@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          phases=[Phase.explicit, Phase.generate])
@given(problems(), st.integers(0, 5))
def test_weight_ramp_is_continuous(problem: tuple[np.ndarray, ...], leg: int) -> None:
    """Where the COP stays reachable with and without the leg (the documented guarantee)."""
    feet, weights, force, moment = problem
    weights = weights.copy()
    weights[leg] = 0.0
    assume(distribute(feet, weights, force, moment, JACS0).feasible)
    weights[leg] = 1.0
    steps = np.linspace(1.0, 0.0, 201)
    prev = np.zeros((6, 3))
    jumps = []
    for w in steps:
        weights[leg] = w
        dist = distribute(feet, weights, force, moment, JACS0)
        assert np.allclose(dist.forces.sum(axis=0), force, rtol=1e-9, atol=1e-9)
        if w < 1.0:
            jumps.append(float(np.abs(dist.forces - prev).max()))
        prev = dist.forces
    # dF per 1/200 of the ramp stays small: no jump (Lipschitz in w, a few N at most)
    assert max(jumps) < 0.05 * force[2] + 2.0, max(jumps)
    assert np.all(prev[leg] == 0.0)
    # the end of the ramp equals the leg out of stance
    weights[leg] = 0.0
    out = distribute(feet, weights, force, moment, JACS0)
    assert np.array_equal(out.forces, prev)


def test_controller_ramps_a_leg_out_and_back_in() -> None:
    gains = PostureConfig(ramp_s=0.1)
    ctl = PostureController(CFG.robot, gains)
    stance = np.ones(6)
    dt = 1.0 / 80.0
    first = ctl.step(Q0, stance, Target(), dt)
    prev = np.array(first.foot_forces)
    stance[2] = 0.0  # L2 lifts
    for k in range(12):
        out = ctl.step(Q0, stance, Target(), dt)
        f = np.array(out.foot_forces)
        assert np.abs(f - prev).max() < 15.0, k  # 1/8 of the load per step, never a jump
        prev = f
    assert out.weights[2] == 0.0 and np.all(f[6:9] == 0.0)
    stance[2] = 1.0
    for _ in range(12):
        out = ctl.step(Q0, stance, Target(), dt)
        f = np.array(out.foot_forces)
        assert np.abs(f - prev).max() < 15.0
        prev = f
    assert out.weights[2] == 1.0
    assert np.allclose(f, first.foot_forces, atol=1e-9)


# ---- somatosensory estimate ----------------------------------------------------------------

def _rot(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cz, sz = math.cos(yaw), math.sin(yaw)
    rz = np.array(((cz, -sz, 0.0), (sz, cz, 0.0), (0.0, 0.0, 1.0)))
    return rz @ heading_rotation(roll, pitch)  # C_N1 = Rz Ry Rx


def _body_feet(pose: tuple[float, ...], world: np.ndarray) -> np.ndarray:
    x, y, h, roll, pitch, yaw = pose
    c_n1 = _rot(roll, pitch, yaw)
    feet: np.ndarray = (world - np.array((x, y, h))) @ c_n1  # W = C_1N (q - r)
    return feet


poses = st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(0.15, 0.25),
                  st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.4, 0.4))


@SETTINGS
@given(poses, st.integers(3, 6), st.permutations(range(6)))
def test_estimate_recovers_known_pose(pose: tuple[float, ...], d: int, order: list[int]) -> None:
    stance = np.zeros(6, dtype=bool)
    stance[order[:d]] = True
    world = np.column_stack([REF, np.where(stance, 0.0, 0.04)])  # swing feet lifted 4 cm
    est, _ = estimate_from_feet(_body_feet(pose, world), stance, REF)
    x, y, h, roll, pitch, yaw = pose
    assert est.plane_ok
    for got, want in ((est.x, x), (est.y, y), (est.height, h), (est.roll, roll), (est.pitch, pitch),
                      (est.yaw, yaw)):
        assert got == pytest.approx(want, abs=1e-9)


def _ik(target: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Newton IK (minimum-norm steps) of every leg to body-frame foot targets."""
    q = q.copy()
    for _ in range(50):
        feet = KIN.foot_positions(q)
        err = target - feet
        if np.abs(err).max() < 1e-13:
            break
        for leg, jac in enumerate(KIN.jacobians(q)):
            q[list(KIN.joint_index[leg])] += np.linalg.pinv(jac) @ err[leg]
    return q


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.20, 0.0, 0.0, 0.0), (0.02, -0.01, 0.18, 0.08, -0.06, 0.1),
                                  (-0.03, 0.02, 0.21, -0.05, 0.1, -0.15)])
def test_estimate_from_joint_angles_through_fk(pose: tuple[float, ...]) -> None:
    world = np.column_stack([REF, np.zeros(6)])
    q = _ik(_body_feet(pose, world), Q0)
    est, feet, _, _ = BodyEstimator(KIN).step(q, np.ones(6, dtype=bool))
    assert np.allclose(feet, _body_feet(pose, world), atol=1e-12)
    assert est.as_array() == pytest.approx(np.array(pose), abs=1e-9)


# ---- virtual model, controller, config, benchmark -------------------------------------------

def test_virtual_model_springs_and_dampers() -> None:
    g = PostureConfig()
    vm = VirtualModel(g)
    est0 = estimate_from_feet(FEET0, np.ones(6, dtype=bool), REF)[0]
    f, m = vm.step(est0, Target(height=0.21, roll=0.1), 0.01)
    assert f[2] == pytest.approx(g.weight_n + g.k_height * 0.01)
    assert m[0] == pytest.approx(g.k_roll * 0.1) and abs(f[0]) < 1e-9 and abs(m[2]) < 1e-9
    moving = Target(vx=0.05).advanced(1.0)
    assert moving.x == pytest.approx(0.05)
    f, _ = vm.step(est0, moving, 0.01)  # est unchanged: zero velocity; spring + damper to the bunny
    assert f[0] == pytest.approx(g.k_fore * 0.05 + g.d_fore * 0.05)


def test_controller_standing_is_deterministic_and_carries_the_weight() -> None:
    outs = [PostureController(CFG.robot, CFG.hlc.posture).step(Q0, np.ones(6), Target(), 1 / 80)
            for _ in range(2)]
    assert outs[0].foot_forces == outs[1].foot_forces and len(outs[0].foot_forces) == 18
    f = np.array(outs[0].foot_forces).reshape(6, 3)
    assert f[:, 2].sum() == pytest.approx(CFG.hlc.posture.weight_n)
    assert np.allclose(f[:, 0].sum(), 0.0, atol=1e-9) and np.allclose(f[:, 1].sum(), 0.0, atol=1e-9)
    assert outs[0].n.sum() == pytest.approx(1.0) and outs[0].feasible


def test_posture_config_section() -> None:
    assert CFG.hlc.posture == PostureConfig()  # the shipped file states the defaults
    with pytest.raises(ConfigError):
        load_config(overrides=["hlc.posture.k_heigth=1.0"])
    with pytest.raises(ConfigError):
        load_config(overrides=["hlc.posture.min_fz_n=-1.0"])
    assert load_config(overrides=["hlc.posture.ramp_s=0.3"]).hlc.posture.ramp_s == 0.3



# ---- the posture step's batched paths held to the per-leg code they replaced, bit for bit -------

@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_stacked_matmul_is_each_legs_matmul_to_the_bit(seed: int) -> None:
    """`PostureController.step` turns the FK's zero-padded (legs, 3, 5) Jacobians with one
    stacked np.matmul; per leg that is the BLAS product `ch @ J_l` of its own 3 x n_l columns,
    bit for bit (both go through the same gemm; this holds it on this machine's BLAS)."""
    rng = np.random.default_rng(seed)
    ch = heading_rotation(float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)))
    q = Q0 + rng.uniform(-0.4, 0.4, Q0.shape)
    _, jac = KIN.feet_and_jacobians(q)
    stacked = np.matmul(ch, jac)
    for i, slots in enumerate(KIN.slots):
        n = len(slots)
        assert np.array_equal(stacked[i, :, :n], ch @ jac[i, :, :n].copy())


def _reference_step(ctl: PostureController, q: np.ndarray, flags: tuple[bool, ...], target: Target,
                    dt: float) -> tuple[object, ...]:
    """`PostureController.step` as it was: the estimator's per-leg Jacobians, np.clip in the
    weight ramp, six `ch @ J_l` and `distribute` on the list."""
    stance = (np.asarray(flags, dtype=np.float64) > 0.5).astype(np.float64)
    est, feet, level, jacs = ctl.estimator.step(q, stance > 0.5)
    if not ctl._started:
        ctl.weights[:] = stance
        ctl._started = True
    else:
        rate = dt / ctl.gains.ramp_s
        ctl.weights += np.clip(stance - ctl.weights, -rate, rate)
    weights = ctl.weights.copy()
    force, moment = ctl.model.step(est, target, dt)
    ch = heading_rotation(est.roll, est.pitch)
    g = ctl.gains
    dist = distribute(level, weights, force, moment, [ch @ np.array(j) for j in jacs], g.min_fz_n,
                      g.max_fz_n, g.max_push_ratio)
    body = dist.forces @ ch
    return (tuple(body.reshape(-1).tolist()), est, force, moment, dist.n, dist.c, dist.cop, weights, feet)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_controller_step_is_the_per_leg_step_to_the_bit(seed: int, track: bool) -> None:
    """A run of `PostureController.step` (legs lifting and landing, weights ramping, the
    footholds tracked or not) against the per-leg code it replaced: the same foot forces,
    estimate, virtual force, distribution and weights, bit for bit."""
    rng = np.random.default_rng(seed)
    fast = PostureController(CFG.robot, CFG.hlc.posture, track_footholds=track)
    slow = PostureController(CFG.robot, CFG.hlc.posture, track_footholds=track)
    flags = (True,) * 6
    for k in range(60):
        if k % 9 == 4:
            flags = tuple(bool(b) for b in rng.random(6) < 0.7)
        q = Q0 + 0.03 * np.sin(0.2 * k + np.arange(len(Q0))) + rng.normal(0.0, 0.003, Q0.shape)
        target = Target(x=0.001 * k, height=0.19, vx=0.08)
        out = fast.step(q, flags, target, 1 / 80)
        want = _reference_step(slow, q, flags, target, 1 / 80)
        got = (out.foot_forces, out.estimate, out.force, out.moment, out.n, out.c, out.cop, out.weights,
               out.feet)
        for a, b in zip(got, want, strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b)) if isinstance(a, np.ndarray) else a == b
