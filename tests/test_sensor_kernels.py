"""The compiled sensors (`sim_backend.sensor_kernels`) against the code they replace, to the bit:
`Sensors.sample` channel by channel on `Mechanics.leg_frame_forces`."""

from __future__ import annotations

import numpy as np

from config import load_config
from llc.clock import VirtualClock
from sim_backend import sensor_kernels as kernels
from sim_backend.mechanics import _leg_frame
from sim_backend.sensors import Sensors
from sim_backend.sim_hal import SimHal

CFG = load_config(None, ["llc.hal=sim"])


def reference(sensors: Sensors, q: np.ndarray, cfrc: np.ndarray, xmat: np.ndarray,
              legs: np.ndarray) -> list[int]:
    """Every channel as `SimHal` read it before: the leg-frame forces (`_leg_frame` on
    `cfrc_ext`'s tibia rows), as lists, then `Sensors.sample` per channel."""
    feet = np.empty((legs.shape[1], 3))
    tibia = legs[kernels.LEG_TIBIA].astype(np.intp)
    coxa = legs[kernels.LEG_COXA].astype(np.intp)
    sign = np.ascontiguousarray(legs[kernels.LEG_SIGN:].T)
    _leg_frame(cfrc, tibia, 3, xmat, coxa, sign, feet)
    rows = feet.tolist()
    return [sensors.sample(0, ch, q, rows) for ch in range(sensors.n_channels)]


def compiled(sensors: Sensors, q: np.ndarray, cfrc: np.ndarray, xmat: np.ndarray,
             legs: np.ndarray) -> list[int]:
    out = np.zeros(sensors.n_channels, dtype=np.int64)
    assert kernels.plain_counts(q, cfrc, xmat, legs, sensors.channel_table(), sensors.max_count,
                                out)
    return list(out.tolist())


def test_plain_counts_are_sample_to_the_bit_on_random_states() -> None:
    """Joint angles and forces well past full scale both ways (the clipping), rotations not
    orthonormal (the arithmetic, not the geometry, is under test)."""
    sensors = Sensors.from_config(CFG)
    hal = SimHal(CFG)
    legs = hal.mechanics.leg_table
    nbody = hal.mechanics.model.nbody
    rng = np.random.default_rng(7)
    for scale in (0.1, 1.0, 30.0, 1e4):
        for _ in range(50):
            q = rng.uniform(-3.0, 3.0, len(CFG.robot.joints)) * min(scale, 3.0)
            cfrc = rng.normal(0.0, 1.0, (nbody, 6)) * scale * 50.0
            xmat = rng.normal(0.0, 1.0, (nbody, 9))
            assert compiled(sensors, q, cfrc, xmat, legs) == reference(sensors, q, cfrc, xmat, legs)


def test_plain_counts_refuse_a_value_that_is_not_finite() -> None:
    sensors = Sensors.from_config(CFG)
    hal = SimHal(CFG)
    q = np.full(len(CFG.robot.joints), np.nan)
    out = np.zeros(sensors.n_channels, dtype=np.int64)
    m = hal.mechanics
    assert not kernels.plain_counts(q, m._cfrc_ext, m._xmat, m.leg_table, sensors.channel_table(),
                                    sensors.max_count, out)


def run(hal: SimHal, ticks: int) -> list[list[int]]:
    """Valves switching in a walking-like pattern; every channel read in turn, one to three a
    tick (strain and pots mixed, some ticks none): the counts read."""
    hal.open(VirtualClock(CFG.llc.tick_hz))
    n = hal.capabilities.analog_channels
    out, got = [0] * n, []
    for k in range(ticks):
        hal.write_outputs(k, (0x5A5A5A5A5A5A >> (k // 160 % 8)) if k % 400 < 300 else 0xFFFF)
        if k % 3:
            chans = tuple((k * 7 + i) % n for i in range(k % 4))
            hal.read_channels(k, chans, out)
            got.append([out[c] for c in chans])
    hal.close()
    return got


def test_sim_hal_reads_what_it_read_channel_by_channel() -> None:
    """`SimHal`'s reads with the compiled, once-a-step counts against the same run through
    `_sample_each` (the code before), bit for bit."""
    fast = SimHal(CFG)
    slow = SimHal(CFG)
    slow._sense = lambda: False  # type: ignore[method-assign]
    assert run(fast, 4000) == run(slow, 4000)
