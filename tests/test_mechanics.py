"""The MuJoCo rigid-body model of Robot 3 (sim_backend/mechanics.py, docs/ROBOT.md)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from config import load_config
from sim_backend.mechanics import (
    BODY_LENGTH_M,
    FOOT_RADIUS_M,
    IN,
    Mechanics,
    MechanicsOptions,
    Shove,
    mj_joint_name,
)

CFG = load_config()
WEIGHT_N = 13.6 * 9.81


def hold(mech: Mechanics, q0: np.ndarray, kp: float = 100.0, kd: float = 1.0) -> np.ndarray:
    """Stiff PD torques that lock the legs at q0."""
    return kp * (q0 - mech.joint_angles()) - kd * mech.joint_velocities()


def run_held(mech: Mechanics, steps: int) -> None:
    q0 = mech.standing_pose()
    for _ in range(steps):
        mech.step(hold(mech, q0))


def test_joints_in_config_order_with_config_ranges() -> None:
    mech = Mechanics.from_config(CFG)
    m = mech.model
    hinges = [i for i in range(m.njnt) if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
    assert len(hinges) == 24
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in hinges]
    assert names == [mj_joint_name(j.name) for j in CFG.robot.joints]
    assert names[:5] == ["L1_bc_gamma", "L1_bc_beta", "L1_bc_alpha", "L1_ctf", "L1_ft"]
    for i, joint in zip(hinges, CFG.robot.joints, strict=True):
        assert m.jnt_limited[i]
        assert m.jnt_range[i] == pytest.approx((joint.min_rad, joint.max_rad))
    assert mech.joint_names == tuple(j.name for j in CFG.robot.joints)
    assert mech.joint_angles().shape == (24,) and mech.joint_velocities().shape == (24,)


def test_ranges_follow_config_overrides() -> None:
    cfg = load_config(overrides=["robot.joints.3.max_rad=1.2"])
    mech = Mechanics.from_config(cfg)
    jid = mujoco.mj_name2id(mech.model, mujoco.mjtObj.mjOBJ_JOINT, "L1_ctf")
    assert mech.model.jnt_range[jid][1] == pytest.approx(1.2)


def test_mass_and_body_length() -> None:
    mech = Mechanics.from_config(CFG)
    assert mech.total_mass_kg() == pytest.approx(13.6, rel=0.01)
    gid = mujoco.mj_name2id(mech.model, mujoco.mjtObj.mjOBJ_GEOM, "torso")
    assert 2 * mech.model.geom_size[gid][0] == pytest.approx(0.762, rel=0.02)
    assert pytest.approx(30 * IN, rel=0.01) == BODY_LENGTH_M


def test_front_leg_workspace_matches_seed_section_5_8() -> None:
    """Seed 5.8: the left front foot's workspace from the shoulder lies in about
    +8..-13 in (x), +13..-7 in (y), +3..-12 in (z)."""
    mech = Mechanics.from_config(CFG, MechanicsOptions(suspended=True))
    m, d = mech.model, mech.data
    lo = np.array([j.min_rad for j in CFG.robot.joints])
    hi = np.array([j.max_rad for j in CFG.robot.joints])
    shoulder = d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "L1_coxa")].copy()
    rng = np.random.default_rng(3)
    feet = []
    for q in rng.uniform(lo, hi, size=(20000, 24)):
        d.qpos[mech._qadr] = q
        mujoco.mj_kinematics(m, d)
        feet.append(mech.foot_positions()[0] - shoulder)
    pts = np.array(feet) / IN
    low, high = pts.min(axis=0), pts.max(axis=0)
    assert low == pytest.approx([-13, -7, -12], abs=2.5)
    assert high == pytest.approx([8, 13, 3], abs=2.5)


def test_passive_robot_dropped_comes_to_rest_above_ground() -> None:
    mech = Mechanics.from_config(CFG, MechanicsOptions(joint_damping=0.3))
    zero = np.zeros(24)
    for _ in range(2500):
        mech.step(zero)
        assert mech.body_pose()[2] > 0.03  # the body box (half height 38 mm) never sinks in
    v = mech.body_velocity()
    assert np.linalg.norm(v[:3]) < 0.005
    assert np.linalg.norm(v[3:]) < 0.05
    assert np.all(mech.foot_positions()[:, 2] > FOOT_RADIUS_M - 0.003)


def test_deterministic_bit_for_bit() -> None:
    shove = (0.05, (20.0, 5.0, 0.0), 0.02)
    opts = MechanicsOptions(joint_damping=0.3, initial_noise_rad=0.05, shoves=(shove,))

    def trajectory(seed: int) -> np.ndarray:
        mech = Mechanics.from_config(CFG, opts)
        mech.reset(seed)
        rows = []
        for k in range(300):
            mech.step(np.full(24, 0.5 * math.sin(k / 20)))
            rows.append(np.concatenate((mech.joint_angles(), mech.body_pose(), mech.foot_forces().ravel())))
        return np.array(rows)

    a, b = trajectory(7), trajectory(7)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, trajectory(8))
    mech = Mechanics.from_config(CFG, opts)
    mech.reset(7)
    first = mech.joint_angles()
    mech.step(np.zeros(24))
    mech.reset(7)
    assert mech.time_s == 0.0 and np.array_equal(mech.joint_angles(), first)


def test_suspended_body_stays_at_height_while_legs_move() -> None:
    mech = Mechanics.from_config(CFG, MechanicsOptions(suspended=True, suspend_height_m=0.5))
    start = mech.joint_angles()
    for k in range(500):
        mech.step(np.full(24, 2.0 * math.sin(k / 30)))
    pose = mech.body_pose()
    assert pose == pytest.approx((0, 0, 0.5, 0, 0, 0), abs=1e-12)
    assert not np.allclose(mech.joint_angles(), start, atol=1e-3)
    assert not mech.contacts().any()


def test_shove_pushes_the_body_in_its_direction() -> None:
    def velocity_after(shoves: tuple[Shove, ...]) -> np.ndarray:
        mech = Mechanics.from_config(CFG, MechanicsOptions(shoves=shoves))
        run_held(mech, 250)
        return mech.body_velocity()[:3]

    calm = velocity_after(())
    shoved = velocity_after((Shove(0.2, (0.0, 150.0, 0.0), 0.05),))
    dv = shoved - calm
    assert dv[1] > 0.05 and abs(dv[1]) > 3 * abs(dv[0])


def test_terrain_steps_where_configured() -> None:
    mech = Mechanics.from_config(CFG, MechanicsOptions(terrain_steps=((0.5, 0.05), (1.0, 0.12))))
    assert mech.ground_height(0.0) == pytest.approx(0.0, abs=1e-9)
    assert mech.ground_height(0.49) == pytest.approx(0.0, abs=1e-9)
    assert mech.ground_height(0.51) == pytest.approx(0.05, abs=1e-9)
    assert mech.ground_height(1.5, y=0.3) == pytest.approx(0.12, abs=1e-9)


def test_foot_forces_sum_to_weight_when_standing() -> None:
    mech = Mechanics.from_config(CFG)
    run_held(mech, 1000)
    forces = mech.foot_forces()
    assert forces.shape == (6, 3)
    assert mech.contacts().all()
    total = forces.sum(axis=0)
    assert total[2] == pytest.approx(WEIGHT_N, rel=0.10)
    assert abs(total[0]) < 0.05 * WEIGHT_N and abs(total[1]) < 0.05 * WEIGHT_N
    assert np.all(forces[:, 2] > 0.05 * WEIGHT_N)  # every foot carries some of it
    assert mech.body_pose()[2] > 0.15
    # the fast path (efc_force of elliptic cones) agrees with MuJoCo's mj_contactForce
    reference = np.zeros((6, 3))
    f6 = np.zeros(6)
    geom = mujoco.mjtObj.mjOBJ_GEOM
    feet = {mujoco.mj_name2id(mech.model, geom, f"{n}_foot"): i for i, n in enumerate(mech.leg_names)}
    for i in range(mech.data.ncon):
        c = mech.data.contact[i]
        mujoco.mj_contactForce(mech.model, mech.data, i, f6)
        world = c.frame.reshape(3, 3).T @ f6[:3]
        if c.geom2 in feet:
            reference[feet[c.geom2]] += world
        elif c.geom1 in feet:
            reference[feet[c.geom1]] -= world
    assert forces == pytest.approx(reference, abs=1e-9)


def test_payload_hangs_on_the_body() -> None:
    mech = Mechanics.from_config(CFG, MechanicsOptions(payload_kg=13.6))
    run_held(mech, 1000)
    assert mech.foot_forces().sum(axis=0)[2] == pytest.approx(2 * WEIGHT_N, rel=0.10)
    assert mech.total_mass_kg() == pytest.approx(13.6, rel=0.01)


def test_step_dt_and_validation() -> None:
    mech = Mechanics.from_config(CFG)
    mech.step(np.zeros(24), dt=0.005)
    assert mech.steps == 5 and mech.time_s == pytest.approx(0.005)
    with pytest.raises(ValueError):
        mech.step(np.zeros(24), dt=0.0015)
    with pytest.raises(ValueError):
        mech.step(np.zeros(23))
    with pytest.raises(ValueError):
        MechanicsOptions(timestep_s=0.0)
    with pytest.raises(ValueError):
        MechanicsOptions(terrain_steps=((1.0, 0.1), (0.5, 0.1)))
    with pytest.raises(ValueError):
        MechanicsOptions(suspended=True, payload_kg=1.0)
    with pytest.raises(ValueError):
        MechanicsOptions(shoves=((0.1, (1.0, 0.0, 0.0), 0.0),))
    assert Mechanics.from_config(CFG, MechanicsOptions(timestep_s=5e-4)).timestep_s == 5e-4


def test_left_and_right_legs_mirror_and_signs_mean_the_same_motion() -> None:
    mech = Mechanics.from_config(CFG, MechanicsOptions(suspended=True))
    m, d = mech.model, mech.data
    base = mech.standing_pose()

    def feet(q: np.ndarray) -> np.ndarray:
        d.qpos[mech._qadr] = q
        mujoco.mj_kinematics(m, d)
        return mech.foot_positions()

    rng = np.random.default_rng(1)
    lo = np.array([j.min_rad for j in CFG.robot.joints])
    hi = np.array([j.max_rad for j in CFG.robot.joints])
    q = rng.uniform(lo, hi)
    names = mech.joint_names
    for i, name in enumerate(names):
        if name.startswith("R"):
            q[i] = q[names.index("L" + name[1:])]  # the right leg copies the left leg's angles
    p = feet(q)
    assert p[1] == pytest.approx(p[0] * [1, -1, 1], abs=1e-9)
    assert p[3] == pytest.approx(p[2] * [1, -1, 1], abs=1e-9)
    assert p[5] == pytest.approx(p[4] * [1, -1, 1], abs=1e-9)
    stand = feet(base)
    for kind, axis, sign in (("bc_gamma", 0, 1), ("bc_beta", 0, -1), ("ctf", 2, 1)):
        for leg_index, leg in enumerate(mech.leg_names):
            name = f"{leg}.{kind}"
            if name not in names:
                continue
            q = base.copy()
            q[names.index(name)] += 0.1
            moved = feet(q)[leg_index] - stand[leg_index]
            assert sign * moved[axis] > 0.005, (name, moved)


def test_leg_frame_forces_standing_level_are_the_world_forces_with_axes_swapped() -> None:
    mech = Mechanics.from_config(CFG)
    run_held(mech, 1000)
    world = mech.foot_forces()
    legs = mech.leg_frame_forces()
    assert legs[:, 2] == pytest.approx(world[:, 2], rel=0.02, abs=0.5)  # coxa upright, body level
    for i, name in enumerate(mech.leg_names):
        outward = 1.0 if name[0] == "L" else -1.0
        assert legs[i, 0] == pytest.approx(outward * world[i, 1], abs=0.02 * WEIGHT_N)
        assert legs[i, 1] == pytest.approx(world[i, 0], abs=0.02 * WEIGHT_N)


def test_joint_state_is_new_arrays_of_the_angles_and_velocities() -> None:
    mech = Mechanics.from_config(CFG)
    run_held(mech, 50)
    q, qd = mech.joint_state()
    assert np.array_equal(q, mech.joint_angles()) and np.array_equal(qd, mech.joint_velocities())
    assert np.array_equal(q, mech.data.qpos[mech._qadr]) and np.array_equal(qd, mech.data.qvel[mech._vadr])
    before = q.copy()
    mech.step(np.zeros(len(mech.joint_names)))
    assert np.array_equal(q, before)  # the caller's, not a view of MjData


def test_leg_frame_forces_from_mujoco_directly_are_those_of_the_world_forces() -> None:
    """Without `world`, `leg_frame_forces` reads cfrc_ext's rows itself (no copy): the same
    bits as from `foot_forces`, walking-like (feet loaded unevenly, the body tilted)."""
    mech = Mechanics.from_config(CFG)
    rng = np.random.default_rng(5)
    for _ in range(300):
        mech.step(rng.normal(0.0, 3.0, len(mech.joint_names)))
        direct = mech.leg_frame_forces()
        assert np.array_equal(direct, mech.leg_frame_forces(mech.foot_forces()))
        assert np.array_equal(direct, mech.leg_frame_forces(mech.foot_forces().tolist()))


@pytest.mark.parametrize("gamma", [-0.6, 0.35])
def test_leg_frame_turns_with_the_coxa(gamma: float) -> None:
    mech = Mechanics.from_config(CFG, MechanicsOptions(suspended=True))
    j = mech.joint_names.index("L1.bc_gamma")
    mech.data.qpos[mech._qadr[j]] = gamma
    mujoco.mj_forward(mech.model, mech.data)
    world = np.zeros((6, 3))
    world[0] = (10.0, 0.0, 0.0)  # pure forward push on L1's foot
    legs = mech.leg_frame_forces(world)
    # bc_gamma turns the coxa about the vertical (axis -z on the left): the forward push splits
    # into the leg plane (outward) and out of it (forward) by the coxa's yaw
    assert legs[0] == pytest.approx((10.0 * math.sin(gamma), 10.0 * math.cos(gamma), 0.0), abs=1e-9)
    assert legs[1:] == pytest.approx(np.zeros((5, 3)), abs=1e-12)


def test_a_second_rest_settle_is_the_first_to_the_bit() -> None:
    """`rest_s`: the settle runs once per robot, start pose and seed in a process; a reset or a
    new plant of the same robot restores its end state, and the run from it is the run from a
    fresh settle, bit for bit (a different seed settles anew)."""
    from sim_backend import mechanics
    def run(mech: Mechanics) -> np.ndarray:
        rows = []
        for k in range(200):
            mech.step(0.5 * np.sin(0.01 * k + np.arange(len(mech.joint_names))))
            rows.append(np.concatenate([mech.data.qpos, mech.data.qvel]))
        return np.array(rows)

    options = MechanicsOptions(rest_s=1.0)
    mechanics._RESTED.clear()
    fresh = run(Mechanics(CFG.robot, options))  # settled here
    assert len(mechanics._RESTED) == 1
    mech = Mechanics(CFG.robot, options)  # restored: another plant of the same robot
    assert np.array_equal(run(mech), fresh)
    mech.reset(0)  # restored again
    assert np.array_equal(run(mech), fresh)
    noisy = MechanicsOptions(rest_s=1.0, initial_noise_rad=0.01)
    other = Mechanics(CFG.robot, noisy)
    other.reset(1)
    first = run(other)
    other.reset(1)
    assert np.array_equal(run(other), first)
    other.reset(2)
    assert not np.array_equal(run(other), first)
