"""The plant's truth rows (sim_backend/truth.py) and their recording by the `sim` HAL."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from config import load_config
from hal.errors import HalError
from llc.clock import VirtualClock
from sim_backend.sim_hal import SimHal
from sim_backend.truth import TruthLayout, TruthRecorder

LAYOUT = TruthLayout.for_robot(joints=24, valves=48, legs=6)


def push(rec: TruthRecorder, value: float) -> None:
    rec.row()[:] = value
    rec.commit()


def test_layout_columns_cover_the_row_once() -> None:
    cols = LAYOUT.slices()
    assert LAYOUT.width == 1 + 6 + 6 + 3 * 24 + 48 + 18 + 6
    covered = sorted(i for sl in cols.values() for i in range(sl.start, sl.stop))
    assert covered == list(range(LAYOUT.width))
    assert cols["body_pose"] == slice(1, 7)


@given(st.lists(st.integers(min_value=0, max_value=12), max_size=30), st.integers(1, 8))
def test_ring_gives_every_row_once_in_order_or_counts_it_dropped(bursts: list[int], capacity: int) -> None:
    rec = TruthRecorder(LAYOUT, capacity)
    value = 0
    seen: list[float] = []
    for n in bursts:
        for _ in range(n):
            push(rec, value)
            value += 1
        rows = rec.drain()
        seen += list(rows[:, 0])
        assert len(rows) == min(n, capacity)
    assert seen == sorted(seen) and len(set(seen)) == len(seen)
    assert len(seen) + rec.dropped == value
    assert rec.pending == 0 and len(rec.drain()) == 0


def test_capacity_must_be_positive() -> None:
    with pytest.raises(ValueError, match="capacity"):
        TruthRecorder(LAYOUT, 0)


def run(overrides: list[str], ticks: int) -> SimHal:
    cfg = load_config(None, ["llc.hal=sim", *overrides])
    hal = SimHal(cfg)
    hal.open(VirtualClock(cfg.llc.tick_hz))
    for k in range(ticks):
        hal.write_outputs(k, 1 << 6 if k < ticks // 2 else 0)  # L1.ctf extensor, then nothing
    return hal


def test_the_sim_hal_records_truth_at_truth_hz_from_tick_zero() -> None:
    hal = run([], 800 * 2 + 10)  # 0.2 s at 8 kHz
    rec = hal.truth_recorder
    rows = rec.drain()
    ticks = rec.column(rows, "tick")[:, 0]
    assert list(ticks) == [80.0 * i for i in range(21)]  # 100 Hz: every 80 ticks, tick 0 first
    last = rows[-1]
    truth = hal.truth()
    assert truth["tick"] == 1600 + 8  # the air is ahead by the step in progress
    pose = rec.column(rows, "body_pose")
    assert pose[-1, 2] < pose[0, 2] and pose[:, 2].min() > 0.12  # sags without air, on its feet
    pressures = rec.column(rows, "chamber_pressures")
    assert pressures.max() > 1e4 and pressures.min() >= 0.0  # the extensor filled
    assert pressures[:, 6].max() > pressures[:, 7].max()
    assert rec.column(rows, "contacts")[-1, 1:].all()  # L1 may have lifted its foot: its CTF extended
    # the last row is the rigid body's current state (tick 1600: the step to 1608 is pending)
    assert np.array_equal(rec.column(rows, "foot_forces")[-1].reshape(6, 3), hal.foot_forces())
    assert tuple(pose[-1]) == hal.body_pose()
    assert np.array_equal(rec.column(rows, "joint_angles")[-1], hal.q)
    assert len(last) == rec.layout.width


def test_truth_rows_are_deterministic() -> None:
    a = run(["sim.truth_hz=1000"], 400).truth_recorder.drain()
    b = run(["sim.truth_hz=1000"], 400).truth_recorder.drain()
    assert len(a) == 50 and np.array_equal(a, b)


def test_a_lagging_consumer_loses_the_oldest_rows_and_they_are_counted() -> None:
    hal = run(["sim.truth_hz=1000"], 8 * 2100 + 5)  # 2.1 s at 1 kHz > the 2 s ring (+ the lags)
    rec = hal.truth_recorder
    rows = rec.drain()
    assert len(rows) == rec.capacity == 2000
    assert rec.dropped == 2101 - 2000
    assert rows[-1, 0] == 8 * 2100


def test_truth_off_and_truth_slower_than_the_pwm_period() -> None:
    assert len(run(["sim.truth_hz=0"], 400).truth_recorder.drain()) == 0
    with pytest.raises(HalError, match=r"truth_hz 50 is below llc\.pwm_hz 80"):
        SimHal(load_config(None, ["llc.hal=sim", "sim.truth_hz=50"]))


def test_truth_hz_must_divide_the_mechanics_rate(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main

    assert main(["bench", "sim", "--set", "sim.truth_hz=300"]) == 2
    assert "truth_hz must be 0 or divide mechanics_hz 1000, got 300" in capsys.readouterr().err
