"""The compiled truth row (`sim_backend.truth_kernels`) against the code it replaces, to the bit."""

from __future__ import annotations

import math

import numpy as np

from config import load_config
from llc.clock import VirtualClock
from sim_backend import truth_kernels
from sim_backend.mechanics import _rpy
from sim_backend.sim_hal import SimHal


def test_rpy_is_mechanics_rpy_to_the_bit() -> None:
    """Unit quaternions, unnormalised ones (the pitch's clip both ways), signed zeros, NaN."""
    rng = np.random.default_rng(3)
    quats = [rng.normal(size=4) for _ in range(3000)]
    quats += [q / np.linalg.norm(q) for q in quats]
    quats += [np.array(q) for q in ((1.0, 0.0, 0.0, 0.0), (-0.0, 0.0, -0.0, 1.0),
                                    (math.nan, 0.1, 0.2, 0.3), (0.5, 0.5, 0.5, 0.5))]
    for quat in quats:
        want = _rpy(quat)
        got = truth_kernels.rpy(*quat.tolist())
        assert np.array_equal(np.array(got), np.array(want), equal_nan=True), quat
        assert [math.copysign(1.0, v) for v in got] == [math.copysign(1.0, v) for v in want]


def reference_row(hal: SimHal) -> np.ndarray:
    """The truth row as `SimHal._record_truth` wrote it before `truth_row`: piece by piece."""
    rec, m = hal.truth_recorder, hal.mechanics
    col = rec.columns
    row = np.zeros(rec.layout.width)
    row[0] = hal.plant_tick
    row[col["body_pose"]] = m.body_pose()
    row[col["body_velocity"]] = m.body_velocity()
    row[col["joint_angles"]] = hal.q
    row[col["joint_velocities"]] = hal.qd
    row[col["joint_torques"]] = hal.applied_torques
    hal.pneumatics.joint_pressures_pa(row[col["chamber_pressures"]].reshape(-1, 2))
    row[col["foot_forces"]] = m.foot_forces().ravel()
    row[col["contacts"]] = m.contacts()
    return row


def test_truth_rows_are_the_rows_written_piece_by_piece() -> None:
    """Standing up and stepping with the valves switching (feet on and off the ground, the
    body moving): every row the plant records equals the old code's row of the same state."""
    cfg = load_config(None, ["llc.hal=sim", "sim.rest_s=0.5", "sim.truth_hz=1000"])
    hal = SimHal(cfg)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    rec = hal.truth_recorder
    rows = 0
    for k in range(12000):
        hal.write_outputs(k, (0x5A5A5A5A5A5A >> (k // 800 % 8)) if k % 2400 < 1600 else 0xFFFFFFFF)
        if rec.pushed > rows:  # the row just taken: the same state is still there
            (got,) = rec.drain()
            assert np.array_equal(got, reference_row(hal)), k
            rows = rec.pushed
    hal.close()
    assert rows > 1000
