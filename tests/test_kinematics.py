"""The robot description without MuJoCo (kinematics/): leg FK and foot Jacobians against the
simulator's MuJoCo model, a finite-difference check, the linkage slope, and the move of the
geometry out of sim_backend.mechanics."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

import kinematics.geometry as geometry
import sim_backend.mechanics as mechanics
from config import load_config
from kinematics.legs import LegKinematics
from kinematics.linkage import Transmissions
from sim_backend.mechanics import Mechanics, MechanicsOptions

CFG = load_config()
KIN = LegKinematics(CFG.robot)
LO = np.array([j.min_rad for j in CFG.robot.joints])
HI = np.array([j.max_rad for j in CFG.robot.joints])
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def suspended() -> Mechanics:
    return Mechanics.from_config(CFG, MechanicsOptions(suspended=True))


def mujoco_feet(mech: Mechanics, q: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Foot sites in the body frame and their translational Jacobians (leg joints' columns)."""
    m, d = mech.model, mech.data
    d.qpos[:] = 0.0
    d.qpos[mech._qadr] = q
    mujoco.mj_forward(m, d)
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    rot = d.xmat[torso].reshape(3, 3)
    feet, jacs = [], []
    for i, leg in enumerate(KIN.legs):
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot")
        feet.append(rot.T @ (d.site_xpos[site] - d.xpos[torso]))
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, None, site)
        jacs.append(rot.T @ jacp[:, [mech._vadr[j] for j in KIN.joint_index[i]]])
    return np.array(feet), jacs


def test_legs_and_joints_follow_the_config_table() -> None:
    assert KIN.legs == ("L1", "R1", "L2", "R2", "L3", "R3")
    assert [len(k) for k in KIN.kinds] == [5, 5, 4, 4, 3, 3]
    assert KIN.kinds[2] == ("bc_gamma", "bc_beta", "ctf", "ft") and KIN.kinds[4] == ("bc_beta", "ctf", "ft")
    names = [j.name for j in CFG.robot.joints]
    for leg, kinds, joints in zip(KIN.legs, KIN.kinds, KIN.joint_index, strict=True):
        assert [names[j] for j in joints] == [f"{leg}.{k}" for k in kinds]
    assert sorted(j for js in KIN.joint_index for j in js) == list(range(24))
    shapes = [jac.shape for jac in KIN.jacobians((LO + HI) / 2)]
    assert shapes == [(3, 5), (3, 5), (3, 4), (3, 4), (3, 3), (3, 3)]


def test_fk_and_jacobian_equal_mujoco_at_random_angles(suspended: Mechanics) -> None:
    rng = np.random.default_rng(6)
    for _ in range(200):
        q = rng.uniform(LO, HI)
        feet, jacs = mujoco_feet(suspended, q)
        np.testing.assert_allclose(KIN.foot_positions(q), feet, rtol=0, atol=1e-12)
        for mine, theirs in zip(KIN.jacobians(q), jacs, strict=True):
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-12)


def test_fk_and_jacobian_equal_mujoco_at_the_range_corners(suspended: Mechanics) -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = np.where(rng.random(24) < 0.5, LO, HI)
        feet, jacs = mujoco_feet(suspended, q)
        np.testing.assert_allclose(KIN.foot_positions(q), feet, rtol=0, atol=1e-12)
        for mine, theirs in zip(KIN.jacobians(q), jacs, strict=True):
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-12)


def test_one_leg_api_matches_the_all_legs_pass() -> None:
    rng = np.random.default_rng(8)
    q = rng.uniform(LO, HI)
    feet, jacs = KIN.foot_positions(q), KIN.jacobians(q)
    for i, leg in enumerate(KIN.legs):
        q_leg = q[list(KIN.joint_index[i])]
        np.testing.assert_array_equal(KIN.forward(leg, q_leg), feet[i])
        np.testing.assert_array_equal(KIN.jacobian(leg, q_leg), jacs[i])
    with pytest.raises(ValueError, match="leg L2 has 4 joints"):
        KIN.forward("L2", [0.0] * 5)
    with pytest.raises(ValueError, match="'X9' is not in the joint table"):
        KIN.forward("X9", [0.0] * 3)
    with pytest.raises(ValueError, match="q must have 24 angles"):
        KIN.solve([0.0] * 23)


def test_batch_equals_the_one_configuration_path_bit_for_bit() -> None:
    rng = np.random.default_rng(9)
    for i, leg in enumerate(KIN.legs):
        cols = list(KIN.joint_index[i])
        q = rng.uniform(LO[cols], HI[cols], (50, len(cols)))
        feet, jacs = KIN.batch(leg, q)
        assert feet.shape == (50, 3) and jacs.shape == (50, 3, len(cols))
        for k in (0, 17, 49):
            np.testing.assert_array_equal(feet[k], KIN.forward(leg, q[k]))
            np.testing.assert_array_equal(jacs[k], KIN.jacobian(leg, q[k]))
    with pytest.raises(ValueError, match=r"expected \(P, 4\) angles"):
        KIN.batch("L2", np.zeros((3, 5)))


def test_jacobian_is_the_derivative_of_fk() -> None:
    rng = np.random.default_rng(9)
    h = 1e-6
    for _ in range(50):
        q = rng.uniform(LO, HI)
        for i, leg in enumerate(KIN.legs):
            q_leg = q[list(KIN.joint_index[i])]
            jac = KIN.jacobian(leg, q_leg)
            for k in range(len(q_leg)):
                dq = np.zeros_like(q_leg)
                dq[k] = h
                fd = (KIN.forward(leg, q_leg + dq) - KIN.forward(leg, q_leg - dq)) / (2 * h)
                np.testing.assert_allclose(jac[:, k], fd, rtol=0, atol=1e-9)


def test_foot_is_the_foot_sphere_centre_and_the_mjcf_site(suspended: Mechanics) -> None:
    """The FK point is the foot sphere's centre (where the site and the foot geom sit); the
    ground contact is FOOT_RADIUS_M lower. Standing: the shoulder STAND_DEPTH_M above it."""
    q = suspended.standing_pose()
    feet, _ = mujoco_feet(suspended, q)
    m, d = suspended.model, suspended.data
    for leg in KIN.legs:
        geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot")
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot")
        np.testing.assert_array_equal(d.geom_xpos[geom], d.site_xpos[site])
        assert m.geom_size[geom][0] == geometry.FOOT_RADIUS_M
    ours = KIN.foot_positions(q)
    np.testing.assert_allclose(ours, feet, atol=1e-12)
    np.testing.assert_allclose(ours[:, 2], -geometry.STAND_DEPTH_M, atol=1e-12)
    # docs/ROBOT.md: the feet land at y = +-0.178, +-0.191, +-0.208 m
    np.testing.assert_allclose(np.abs(ours[:, 1]), [0.178, 0.178, 0.191, 0.191, 0.208, 0.208], atol=1e-3)
    np.testing.assert_allclose(ours[0::2, 1], -ours[1::2, 1])  # right mirrors left


def test_mechanics_takes_its_geometry_from_kinematics() -> None:
    assert mechanics.LEG_GEOMETRY is geometry.LEG_GEOMETRY
    assert mechanics.LegGeometry is geometry.LegGeometry
    assert mechanics.FEMUR_OFFSET_RAD == geometry.FEMUR_OFFSET_RAD == math.radians(45.0)
    assert mechanics.JOINT_KINDS is geometry.JOINT_KINDS
    assert mechanics.FOOT_RADIUS_M is geometry.FOOT_RADIUS_M
    assert mechanics.standing_angle is geometry.standing_angle


def test_kinematics_and_the_background_work_import_without_mujoco_or_the_simulator() -> None:
    code = ("import sys, kinematics.geometry, kinematics.legs, kinematics.linkage, "
            "llc.control.background; "
            "bad = [m for m in sys.modules if m == 'mujoco' or m.startswith('sim_backend')]; "
            "assert not bad, bad")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env=env, timeout=60)


def test_linkage_slope_is_the_derivative_of_the_moment_arm() -> None:
    tr = Transmissions(CFG.robot.joints, CFG.sim.pneumatics.stroke_margin)
    rng = np.random.default_rng(10)
    h = 1e-6
    for _ in range(50):
        q = rng.uniform(LO - 0.2, HI + 0.2)
        arm, slope = tr.moment_arm_and_slope(q)
        np.testing.assert_array_equal(arm, tr.geometry(q)[1])  # bit for bit
        fd = (tr.moment_arm(q + h) - tr.moment_arm(q - h)) / (2 * h)
        inside = (q > LO + h) & (q < HI - h)
        np.testing.assert_allclose(slope[inside], fd[inside], rtol=0, atol=1e-8)
        assert np.all(slope[(q < LO) | (q > HI)] == 0.0)


def test_moment_arm_at_is_the_linkage_geometry_bit_for_bit() -> None:
    from config import load_config
    from kinematics.linkage import Transmissions

    cfg = load_config()
    tr = Transmissions(cfg.robot.joints, cfg.sim.pneumatics.stroke_margin)
    rng = np.random.default_rng(3)
    q = rng.uniform(tr.min_rad, tr.max_rad)
    arms = tr.geometry(q)[1]
    assert [tr.moment_arm_at(j, float(q[j])) for j in range(len(q))] == arms.tolist()


def test_the_compiled_all_legs_pass_is_the_float_chain_to_the_bit() -> None:
    """`feet_and_jacobians` and `solve` (one compiled call for every leg) give the float
    chain's numbers exactly (`forward` and `jacobian`, one leg at a time in Python), at random
    angles inside and beyond the ranges."""
    cfg = load_config()
    kin = LegKinematics(cfg.robot)
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(-2.0, 2.0, kin.n_joints)
        feet, jac = kin.feet_and_jacobians(q)
        tuple_feet, tuple_rows = kin.solve(q.tolist())
        for i, (leg, index) in enumerate(zip(kin.legs, kin.joint_index, strict=True)):
            n = len(index)
            want_foot, want_jac = kin.forward(leg, q[list(index)]), kin.jacobian(leg, q[list(index)])
            assert np.array_equal(feet[i], want_foot) and np.array_equal(np.array(tuple_feet[i]), want_foot)
            assert np.array_equal(jac[i, :, :n], want_jac)
            assert np.array_equal(np.array(tuple_rows[i]), want_jac)
            assert not jac[i, :, n:].any()
