"""The LLC's compiled background step (llc/control/background_kernels.py) against the code it
replaced, bit for bit: `BackgroundKinematics.angles` (numpy), `LegKinematics.solve`,
`Transmissions.moment_arm_and_slope` (numpy) and `FootForceFeedforward.torques` (Python)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from kinematics.legs import LegKinematics
from kinematics.linkage import Transmissions
from llc.control.background import BackgroundKinematics, FootForceFeedforward, KinematicsTable

CFG = load_config()
JOINTS = CFG.robot.joints
N = len(JOINTS)
LEGS = 6
FULL = (1 << CFG.robot.adc.bits) - 1
KIN = LegKinematics(CFG.robot)
TRANS = Transmissions(JOINTS, CFG.sim.pneumatics.stroke_margin)
FF = FootForceFeedforward(KIN)


def bits(values: object) -> bytes:
    """A float sequence's exact bits (-0.0 differs from 0.0, every NaN from a number)."""
    return np.asarray(values, dtype=np.float64).tobytes()


def reference(q: np.ndarray, forces: tuple[float, ...]) -> KinematicsTable:
    """The table as `_compute` made it before the compiled step: numpy and the float chain."""
    angles = tuple(q.tolist())
    feet, jacobians = KIN.solve(angles)
    arm, slope = TRANS.moment_arm_and_slope(q)
    return KinematicsTable(seq=0, q=angles, feet=feet, jacobians=jacobians, moment_arm=tuple(arm.tolist()),
                           moment_arm_slope=tuple(slope.tolist()), forces=forces,
                           tau_ff=FF.torques(jacobians, forces))


def assert_same(table: KinematicsTable, ref: KinematicsTable) -> None:
    assert bits(table.q) == bits(ref.q)
    assert [bits(f) for f in table.feet] == [bits(f) for f in ref.feet]
    assert len(table.jacobians) == len(ref.jacobians)
    for mine, theirs in zip(table.jacobians, ref.jacobians, strict=True):
        assert [len(r) for r in mine] == [len(r) for r in theirs]
        assert [bits(r) for r in mine] == [bits(r) for r in theirs]
        assert all(type(v) is float for row in mine for v in row)
    assert bits(table.moment_arm) == bits(ref.moment_arm)
    assert bits(table.moment_arm_slope) == bits(ref.moment_arm_slope)
    assert bits(table.tau_ff) == bits(ref.tau_ff)
    assert table.forces is ref.forces or table.forces == ref.forces
    for field in (table.q, table.moment_arm, table.moment_arm_slope, table.tau_ff):
        assert type(field) is tuple and all(type(v) is float for v in field)


force = st.floats(-60.0, 60.0, allow_nan=False)
leg_force = st.one_of(st.just((0.0, 0.0, 0.0)), st.tuples(force, force, force))
forces_st = st.lists(leg_force, min_size=LEGS, max_size=LEGS).map(lambda fs: tuple(v for f in fs for v in f))
# angles across each joint's range and beyond it (the geometry is held at the limits there),
# and the limits themselves
angle = st.floats(-0.6, 0.6, allow_nan=False)


@settings(max_examples=300)
@given(st.lists(angle, min_size=N, max_size=N), st.lists(st.sampled_from([None, "lo", "hi"]),
       min_size=N, max_size=N), forces_st)
def test_the_step_at_angles_is_the_reference_to_the_bit(offsets: list[float], edges: list[str | None],
                                                         forces: tuple[float, ...]) -> None:
    q = np.array([(j.min_rad if e == "lo" else j.max_rad if e == "hi" else (j.min_rad + j.max_rad) / 2 + d)
                  for j, d, e in zip(JOINTS, offsets, edges, strict=True)])
    bg = BackgroundKinematics.from_config(CFG)
    bg.set_foot_forces(forces)
    assert_same(bg.table_at(q), reference(q, bg.foot_forces))


@settings(max_examples=300)
@given(st.lists(st.integers(0, FULL), min_size=CFG.robot.adc.channels, max_size=CFG.robot.adc.channels),
       forces_st)
def test_the_step_from_pot_counts_is_the_reference_to_the_bit(counts: list[int],
                                                              forces: tuple[float, ...]) -> None:
    bg = BackgroundKinematics.from_config(CFG)
    bg.set_foot_forces(forces)
    q = bg.angles(counts)  # numpy's mapping: the reference's angles
    for raw in (counts, tuple(counts), np.array(counts)):
        table = bg.table_for(raw)
        assert_same(table, reference(q, bg.foot_forces))


def test_the_initial_table_and_a_step_after_it_keep_their_own_values() -> None:
    bg = BackgroundKinematics.from_config(CFG)
    first = bg.published
    assert_same(first, reference(np.array(TRANS.mid_rad), FF.zero))
    counts = [FULL // 3] * CFG.robot.adc.channels
    second = bg.step(counts)
    assert second is bg.published and second.seq == 1
    assert_same(first, reference(np.array(TRANS.mid_rad), FF.zero))  # the buffers are not the table's
    assert_same(second, reference(bg.angles(counts), FF.zero))


def test_a_caller_s_angles_are_not_written() -> None:
    bg = BackgroundKinematics.from_config(CFG)
    q = np.array(TRANS.mid_rad) + 0.1
    before = q.copy()
    bg.table_at(q)
    assert bits(q) == bits(before)


def test_nan_angles_give_what_numpy_gave() -> None:
    """Not a pot reading (counts are integers), but `table_at` takes any angles: NaN goes
    through numpy's maximum/minimum and mask as it did."""
    q = np.array(TRANS.mid_rad)
    q[3] = math.nan
    bg = BackgroundKinematics.from_config(CFG)
    bg.set_foot_forces([0.0, 0.0, 20.0] * LEGS)
    with np.errstate(invalid="ignore"):
        assert_same(bg.table_at(q), reference(q, bg.foot_forces))


def slow_validate(forces: tuple[float, ...]) -> tuple[float, ...]:
    """`validate` through its general path (a list takes it), as before the tuple's fast path."""
    return FF.validate(list(forces))


@settings(max_examples=400)
@given(st.lists(st.one_of(st.floats(-450.0, 450.0), st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([0.0, -0.0, 400.0, -400.0, 230.94, 230.95])),
                min_size=3 * LEGS, max_size=3 * LEGS))
def test_a_foot_forces_tuple_is_validated_as_the_general_path_does(values: list[float]) -> None:
    forces = tuple(values)
    try:
        expected: tuple[float, ...] | str = slow_validate(forces)
    except ValueError as exc:
        expected = str(exc)
    try:
        got: tuple[float, ...] | str = FF.validate(forces)
    except ValueError as exc:
        got = str(exc)
    if isinstance(expected, str):
        assert got == expected
    else:
        assert isinstance(got, tuple) and bits(got) == bits(expected)
