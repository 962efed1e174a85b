"""The run-time IK's compiled Newton (`hlc.ik.compiled`) against its numpy reference
(`kinematics.legs`, `hlc.ik.strain_energy`): the chain to 1e-12, the solutions to 1e-9 rad."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from hlc.ik import compiled
from hlc.ik.strain_energy import LegModel, leg_models, newton_equilibrium_reference
from hlc.ik.tracker import BodyIK
from kinematics.legs import LegKinematics

CFG = load_config()
MODELS = leg_models(CFG.robot)
LEGS = list(MODELS)
offsets = st.lists(st.floats(-0.4, 0.4), min_size=5, max_size=5)


def _leg(i: int) -> tuple[LegModel, np.ndarray, np.ndarray]:
    leg = MODELS[LEGS[i]]
    slots, geom = leg.chain_arrays
    return leg, slots, geom


@given(st.integers(0, len(LEGS) - 1), offsets)
@settings(max_examples=200)
def test_the_compiled_chain_is_the_kinematics_chain(i: int, offset: list[float]) -> None:
    leg, slots, geom = _leg(i)
    q = leg.q_mr + np.array(offset[:leg.n])
    foot, jac = np.empty(3), np.empty((3, leg.n))
    compiled.chain(q, slots, geom, foot, jac)
    assert np.max(np.abs(foot - leg.fk(q))) < 1e-12
    assert np.max(np.abs(jac - leg.jacobian(q))) < 1e-12
    assert np.max(np.abs(compiled.hessian(q, slots, geom) - leg.hessian(q))) < 1e-9


@given(st.integers(0, len(LEGS) - 1), offsets, offsets, st.integers(-1, 4))
@settings(max_examples=200)
def test_the_compiled_newton_solves_as_the_reference_does(i: int, start: list[float], goal: list[float],
                                                          held: int) -> None:
    leg, slots, geom = _leg(i)
    q0 = leg.q_mr + 0.5 * np.array(start[:leg.n])
    target = leg.fk(leg.q_mr + np.array(goal[:leg.n]))
    free = np.ones(leg.n, dtype=bool)
    if 0 <= held < leg.n:
        free[held] = False
    force = np.zeros(3)
    q_ref, f_ref, n_ref = newton_equilibrium_reference(leg, target, q0, force, free, 1e-7, iters=6)
    q_c, f_c, n_c = compiled.newton_equilibrium(q0, force, slots, geom, leg.k, leg.q_mr, target, free,
                                                1e-7, 6, 0.2)
    if not np.all(np.isfinite(q_ref)):
        assert not np.all(np.isfinite(q_c))
        return
    assert np.max(np.abs(q_c - q_ref)) < 1e-9
    assert np.max(np.abs(f_c - f_ref)) < 1e-6 * (1.0 + float(np.max(np.abs(f_ref))))
    assert n_c == n_ref


def test_a_walking_trajectory_gives_the_reference_postures() -> None:
    """Every leg's tracker over 300 periods of its foot moving (into joint limits, and some
    targets just out of reach),
    compiled (`solve`) and spelled out in numpy (`solve_reference`): the same joint angles to
    1e-9 rad and the same held joints every period. Beyond the leg's reach both give the
    nearest posture inside the limits, a damped least-squares iteration that does not
    converge (the posture is not unique): the same miss and foot error to 1e-9 m from one
    start."""
    kin = LegKinematics(CFG.robot)
    q0 = np.array([(j.min_rad + j.max_rad) / 2 for j in CFG.robot.joints])
    feet0 = kin.foot_positions(q0)
    fast = BodyIK.for_robot(CFG.robot, kin.joint_index, q0)
    slow = BodyIK.for_robot(CFG.robot, kin.joint_index, q0)
    worst, held_somewhere = 0.0, False
    for p in range(300):
        phase = 2 * np.pi * p / 80 + np.arange(6)[:, None]
        feet = feet0 + np.hstack([0.12 * np.sin(phase), 0.01 * np.cos(phase), 0.08 * np.cos(phase)])
        for i in range(6):
            a, b = fast.trackers[i].solve(feet[i]), slow.trackers[i].solve_reference(feet[i])
            assert a.held == b.held and a.reached == b.reached
            held_somewhere |= any(a.held)
            worst = max(worst, float(np.max(np.abs(a.q - b.q))))
    assert worst < 1e-9 and held_somewhere
    far = feet0 + np.array([0.0, 0.0, -0.6])  # 0.6 m below: beyond every leg's reach
    for i in range(6):
        fast.trackers[i].reset(q0[list(kin.joint_index[i])])
        slow.trackers[i].reset(q0[list(kin.joint_index[i])])
        a, b = fast.trackers[i].solve(far[i]), slow.trackers[i].solve_reference(far[i])
        assert not a.reached and not b.reached and a.held == b.held
        assert abs(a.error_m - b.error_m) < 1e-9
    assert [t.misses for t in fast.trackers] == [t.misses for t in slow.trackers]


def test_all_legs_in_one_call_are_each_legs_solve_to_the_bit() -> None:
    """`BodyIK.solve` of every leg (one compiled call, `track_legs`) against the same trajectory
    solved leg by leg (`solve(feet, legs=...)`, each tracker's own call): the same joint angles,
    held joints, errors and misses, bit for bit, through joint limits and out of reach."""
    kin = LegKinematics(CFG.robot)
    q0 = np.array([(j.min_rad + j.max_rad) / 2 for j in CFG.robot.joints])
    feet0 = kin.foot_positions(q0)
    together = BodyIK.for_robot(CFG.robot, kin.joint_index, q0)
    apart = BodyIK.for_robot(CFG.robot, kin.joint_index, q0)
    for p in range(200):
        phase = 2 * np.pi * p / 80 + np.arange(6)[:, None]
        feet = feet0 + np.hstack([0.12 * np.sin(phase), 0.01 * np.cos(phase), 0.08 * np.cos(phase)])
        if p % 50 == 49:
            feet = feet + np.array([0.0, 0.0, -0.6])  # beyond every leg's reach
        qa, ra = together.solve(feet)
        qb, rb = apart.solve(feet, legs=range(6))
        assert np.array_equal(qa, qb)
        assert [(r.held, r.reached, r.error_m) for r in ra] == [(r.held, r.reached, r.error_m) for r in rb]
    assert [t.misses for t in together.trackers] == [t.misses for t in apart.trackers]
    assert sum(t.misses for t in together.trackers) > 0
    with pytest.raises(ValueError, match="finite"):
        together.solve(np.full((6, 3), np.nan))


def test_all_legs_solves_interleaved_with_per_leg_solves_and_resets_stay_each_legs_solve() -> None:
    """`BodyIK` keeps the legs' padded state between all-legs solves; a tracker whose state was
    replaced in between (its own solve, a reset, `BodyIK.reset`) is read back. Against a twin
    that solves leg by leg only: the same answers, bit for bit; the results and the trackers'
    state are not views of one another."""
    kin = LegKinematics(CFG.robot)
    q0 = np.array([(j.min_rad + j.max_rad) / 2 for j in CFG.robot.joints])
    feet0 = kin.foot_positions(q0)
    mixed = BodyIK.for_robot(CFG.robot, kin.joint_index, q0)
    apart = BodyIK.for_robot(CFG.robot, kin.joint_index, q0)
    for p in range(120):
        phase = 2 * np.pi * p / 40 + np.arange(6)[:, None]
        feet = feet0 + np.hstack([0.1 * np.sin(phase), 0.01 * np.cos(phase), 0.06 * np.cos(phase)])
        if p % 10 == 3:  # one leg on its own
            ra, rb = mixed.trackers[p % 6].solve(feet[p % 6]), apart.trackers[p % 6].solve(feet[p % 6])
            assert np.array_equal(ra.q, rb.q)
        if p % 17 == 5:
            qr = q0 + 0.05 * np.sin(np.arange(len(q0)) + p)
            mixed.trackers[p % 6].reset(qr[list(kin.joint_index[p % 6])])
            apart.trackers[p % 6].reset(qr[list(kin.joint_index[p % 6])])
        if p == 60:
            mixed.reset(q0)
            apart.reset(q0)
        qa, ra_all = mixed.solve(feet)
        qb, rb_all = apart.solve(feet, legs=range(6))
        assert np.array_equal(qa, qb)
        assert [(r.held, r.reached, r.error_m) for r in ra_all] == \
            [(r.held, r.reached, r.error_m) for r in rb_all]
        for t, u, r in zip(mixed.trackers, apart.trackers, ra_all, strict=True):
            assert np.array_equal(t.q, u.q) and np.array_equal(t.force, u.force)
            assert np.array_equal(t.held, u.held) and np.array_equal(r.q, t.q)
            assert not np.shares_memory(r.q, t.q)
