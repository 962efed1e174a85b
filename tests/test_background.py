"""The LLC's background work (llc/control/background.py): tau = -J^T F from the posture
controller's foot forces, the moment-arm table, the one immutable table the tick reads."""

from __future__ import annotations

import dataclasses
import sys
import threading

import mujoco
import numpy as np
import pytest

from config import load_config
from kinematics.legs import LegKinematics
from kinematics.linkage import Transmissions
from llc.control.background import (
    MAX_FOOT_FORCE_N,
    BackgroundKinematics,
    FootForceFeedforward,
    KinematicsTable,
)
from llc.control.joint_law import MODE_POSITION_FF, SpringLaw
from protocol.catalog import FootForces
from sim_backend.mechanics import Mechanics, MechanicsOptions

CFG = load_config()
JOINTS = CFG.robot.joints
LO = np.array([j.min_rad for j in JOINTS])
HI = np.array([j.max_rad for j in JOINTS])
FULL = (1 << CFG.robot.adc.bits) - 1


def make() -> BackgroundKinematics:
    return BackgroundKinematics.from_config(CFG)


def random_forces(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-60.0, 60.0, (6, 3))


def test_virtual_work_tau_dot_dq_equals_the_pushing_force_dot_dx() -> None:
    """tau = -J^T F: the joints' work through a small dq is the work the foot does against the
    ground reaction F, (-F) . dx, with dx from the forward kinematics (not from J)."""
    bg, kin = make(), LegKinematics(CFG.robot)
    rng = np.random.default_rng(1)
    for _ in range(30):
        q = rng.uniform(LO + 0.01, HI - 0.01)
        f = random_forces(rng)
        bg.set_foot_forces(f.ravel().tolist())
        tau = np.array(bg.step_angles(q).tau_ff)
        dq = rng.uniform(-1.0, 1.0, 24) * 1e-6
        dx = kin.foot_positions(q + dq / 2) - kin.foot_positions(q - dq / 2)
        for i, joints in enumerate(kin.joint_index):
            terms = tau[list(joints)] * dq[list(joints)]
            work_joints, work_foot = float(terms.sum()), float(-f[i] @ dx[i])
            # the terms nearly cancel in the sum: compare on their scale
            assert abs(work_joints - work_foot) <= 1e-8 * float(np.abs(terms).sum())


def test_torques_balance_the_ground_reaction_in_mujoco() -> None:
    """Physical sign check: the ground reaction F applied at each foot site of the MuJoCo model
    (mj_applyFT) plus the feed-forward torques leaves no net generalised force on any joint."""
    mech = Mechanics.from_config(CFG, MechanicsOptions(suspended=True))
    m, d = mech.model, mech.data
    bg = make()
    rng = np.random.default_rng(2)
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    for _ in range(10):
        q = rng.uniform(LO, HI)
        f = random_forces(rng)
        d.qpos[mech._qadr] = q
        mujoco.mj_forward(m, d)
        bg.set_foot_forces(f)
        tau = np.array(bg.step_angles(q).tau_ff)
        qfrc = np.zeros(m.nv)
        rot = d.xmat[torso].reshape(3, 3)  # body -> world (identity when suspended)
        for i, leg in enumerate(bg.legs):
            site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot")
            body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_tibia")
            mujoco.mj_applyFT(m, d, rot @ f[i], np.zeros(3), d.site_xpos[site].copy(), body, qfrc)
        np.testing.assert_allclose(qfrc[mech._vadr] + tau, 0.0, atol=1e-9)


def test_standing_support_pushes_the_femurs_down() -> None:
    """Standing: ground reactions up (F_z > 0) need CTF torques toward femur down (negative)."""
    bg = make()
    q = Mechanics.from_config(CFG).standing_pose()
    bg.set_foot_forces([0.0, 0.0, 133.4 / 6] * 6)
    table = bg.step_angles(q)
    ctf = [j for j, jc in enumerate(JOINTS) if jc.name.endswith(".ctf")]
    assert all(table.tau_ff[j] < -0.5 for j in ctf)


def test_legs_not_in_stance_get_zero_torque() -> None:
    bg = make()
    rng = np.random.default_rng(3)
    f = random_forces(rng)
    swing = [1, 2, 5]  # R1, L2, R3 in swing: zero force
    f[swing] = 0.0
    bg.set_foot_forces(f)
    table = bg.step_angles(rng.uniform(LO, HI))
    kin = bg.kinematics
    for i, joints in enumerate(kin.joint_index):
        values = [table.tau_ff[j] for j in joints]
        if i in swing:
            assert values == [0.0] * len(joints)
        else:
            assert any(v != 0.0 for v in values)


def test_tau_is_j_transpose_f_by_hand() -> None:
    """The published Jacobians and torques agree: tau_j = -(J^T F)_j, leg by leg."""
    bg = make()
    rng = np.random.default_rng(4)
    f = random_forces(rng)
    bg.set_foot_forces(f)
    table = bg.step_angles(rng.uniform(LO, HI))
    for i, joints in enumerate(bg.kinematics.joint_index):
        jac = np.array(table.jacobians[i])
        np.testing.assert_allclose([table.tau_ff[j] for j in joints], -jac.T @ f[i], rtol=1e-14, atol=1e-14)
    assert table.forces == tuple(f.ravel().tolist())


def test_a_foot_forces_message_goes_in_as_it_is() -> None:
    bg = make()
    msg = FootForces(force=tuple(float(v) for v in range(18)))
    bg.set_foot_forces(msg.force)
    assert bg.foot_forces == msg.force
    bg.clear_foot_forces()
    assert bg.step([2048] * CFG.robot.adc.channels).tau_ff == (0.0,) * 24


@pytest.mark.parametrize(("index", "value", "match"), [
    (4, float("nan"), "leg R1: fy must be finite"),
    (17, float("inf"), "leg R3: fz must be finite"),
    (6, -1000.0, r"leg L2: fx -1000 N is beyond ±400 N"),
    (0, "12", "leg L1: fx must be a number"),
    (2, True, "leg L1: fz must be a number"),
])
def test_invalid_forces_are_refused_naming_leg_and_component(index: int, value: object, match: str) -> None:
    bg = make()
    good = [1.0, 2.0, 30.0] * 6
    bg.set_foot_forces(good)
    bad: list[object] = list(good)
    bad[index] = value
    with pytest.raises(ValueError, match=match):
        bg.set_foot_forces(bad)  # type: ignore[arg-type]
    assert bg.foot_forces == tuple(good)  # the previous forces stay


def test_force_magnitude_and_count_are_checked() -> None:
    ff = FootForceFeedforward(LegKinematics(CFG.robot), max_force_n=100.0)
    f = [0.0] * 18
    f[9:12] = [70.0, 0.0, 80.0]  # each component within 100 N, |F| = 106 N
    with pytest.raises(ValueError, match=r"leg R2: \|F\| 106\.3\d* N .*fx 70, fy 0, fz 80.* beyond 100 N"):
        ff.validate(f)
    with pytest.raises(ValueError, match="need 18 values"):
        ff.validate([0.0] * 17)
    assert ff.validate(np.full((6, 3), 50.0)) == (50.0,) * 18
    assert ff.validate([[1.0, 2.0, 3.0]] * 6) == (1.0, 2.0, 3.0) * 6
    with pytest.raises(ValueError, match="max_force_n"):
        FootForceFeedforward(LegKinematics(CFG.robot), max_force_n=float("nan"))
    assert make().feedforward.max_force_n == MAX_FOOT_FORCE_N


def test_the_published_table_is_immutable_and_replaced_whole() -> None:
    bg = make()
    first = bg.published
    assert first.seq == 0 and first.tau_ff == (0.0,) * 24
    assert first.q == pytest.approx(tuple((LO + HI) / 2))
    bg.set_foot_forces([5.0, -3.0, 20.0] * 6)
    second = bg.step([1000 + 50 * j for j in range(CFG.robot.adc.channels)])
    assert bg.published is second and second is not first and second.seq == 1
    assert first.seq == 0 and first.tau_ff == (0.0,) * 24  # the old one untouched
    with pytest.raises(dataclasses.FrozenInstanceError):
        second.tau_ff = (1.0,) * 24  # type: ignore[misc]

    def all_tuples(value: object) -> bool:
        if isinstance(value, tuple):
            return all(all_tuples(v) for v in value)
        return isinstance(value, int | float)

    for field in dataclasses.fields(KinematicsTable):
        assert all_tuples(getattr(second, field.name)), field.name
    assert len(second.jacobians) == 6 and [len(r) for r in second.jacobians[4]] == [3, 3, 3]


def test_a_reader_thread_never_sees_a_mixed_table() -> None:
    """While steps publish tables at changing angles and forces, a tick-like reader sees only
    whole tables: each one's angles, forces and torques belong together."""
    bg = make()
    kin = bg.kinematics
    mid, span = (LO + HI) / 2, (HI - LO) / 4

    def angles(k: int) -> np.ndarray:
        result: np.ndarray = mid + span * np.sin(0.37 * k + np.arange(24))
        return result

    def forces(k: int) -> list[float]:
        return [10.0 * np.sin(0.5 * k + i) for i in range(18)]

    stop = threading.Event()
    seen: list[KinematicsTable] = []

    want = [0]  # every 10th step the writer waits (bounded) until the reader has seen it
    newest = [0]  # the newest table the reader has seen: the writer's condition
    caught_up = threading.Event()

    def reader() -> None:
        while not stop.is_set() and len(seen) < 1_000_000:
            table = bg.published
            seen.append(table)
            if table.seq > newest[0]:
                newest[0] = table.seq
            # a wake-up only: a reader preempted between this comparison and set() may set it
            # for an older want, after the writer cleared it; the writer checks `newest`
            if table.seq >= want[0]:
                caught_up.set()

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: mid-step included
    thread = threading.Thread(target=reader)
    thread.start()
    try:
        for k in range(1, 301):
            bg.set_foot_forces(forces(k))
            if k % 10 == 0:
                want[0] = k  # first: from now on only table k or later sets the event
                caught_up.clear()
            bg.step_angles(angles(k))
            if k % 10 == 0:
                while newest[0] < k:
                    assert caught_up.wait(timeout=30.0), f"the reader never saw table {k}"
                    caught_up.clear()
    finally:
        stop.set()
        thread.join()
        sys.setswitchinterval(interval)
    tables = {t.seq: t for t in seen if t.seq > 0}
    assert len(tables) >= 30  # at least the 30 the writer waited for
    for seq, t in tables.items():
        assert t.q == tuple(angles(seq).tolist())
        assert t.forces == tuple(forces(seq))
        _, jacs = kin.solve(t.q)
        assert t.tau_ff == bg.feedforward.torques(jacs, t.forces)


def test_moment_arm_table_matches_the_linkage() -> None:
    bg = make()
    tr = Transmissions(JOINTS, CFG.sim.pneumatics.stroke_margin)
    rng = np.random.default_rng(5)
    for _ in range(20):
        raw = rng.integers(1, FULL, CFG.robot.adc.channels)
        table = bg.step(raw.tolist())
        q = np.array(CFG.robot.joint_angles([int(c) for c in raw]))
        np.testing.assert_allclose(table.q, q, rtol=0, atol=1e-12)
        arm = tr.moment_arm(np.array(table.q))
        assert table.moment_arm == tuple(arm.tolist())  # at the table's angles: bit for bit
        for j in range(24):
            assert bg.moment_arm(j, table.q[j]) == table.moment_arm[j]
        # the tick's newer angle: first-order correction, error O(dq^2)
        dq = rng.uniform(-0.02, 0.02, 24)
        exact = tr.moment_arm(np.array(table.q) + dq)
        for j in range(24):
            # inside the stops at both angles (the pots read 0.05 rad beyond them, where the
            # cylinder's stroke margin bends the linkage's curve)
            if LO[j] < table.q[j] + dq[j] < HI[j] and LO[j] < table.q[j] < HI[j]:
                assert bg.moment_arm(j, table.q[j] + dq[j]) == pytest.approx(exact[j], rel=2e-3)


def test_the_moment_arm_plugs_into_the_spring_law() -> None:
    bg = make()
    law = SpringLaw.from_config(CFG, bg.moment_arm, CFG.sim.pneumatics.supply_pa)
    raw = [2048] * CFG.robot.adc.channels
    bg.step(raw)
    for j, jc in enumerate(JOINTS):
        law.publish(j, MODE_POSITION_FF, q_set=(jc.min_rad + jc.max_rad) / 2 + 0.1, stiffness=10.0,
                    tau_ff=bg.tau_ff(j))
    for j in range(24):
        assert law.duty(j, 0, 0, raw) is not None
    assert not any(law.faults)
    q = bg.published.q
    assert law.force == pytest.approx([law.torque[j] / bg.moment_arm(j, q[j]) for j in range(24)])

