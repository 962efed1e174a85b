"""The sensors' tick path, compiled (numba): every plain channel's ADC counts in one call.

Why: the HAL samples a channel or two a tick, and in the walk a Python `Sensors.sample` and
the leg-frame forces behind it (`Mechanics.leg_frame_forces`, a numba call of seven arrays,
then a list of its rows) cost more than the arithmetic many times over. A plain channel (no
filter, no noise, no fault: the defaults) reads a function of the mechanics state alone, which
changes once a mechanics step, so `SimHal` takes all the channels at once, at the first read
after a step, and each read is a list lookup.

The arithmetic is `Sensors.sample`'s and `mechanics._leg_frame`'s, the same operations in the
same order, no fast-math (no reassociation, no fused multiply-add): the same bits
(`tests/test_sensor_kernels.py` holds them to those, state by state).

No I/O, no allocation: every array is the caller's, preallocated.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

UNWIRED, POT, STRAIN = 0, 1, 2  # `sensors`'s channel kinds
# rows of the channel table (`Sensors.channel_table`), one column per channel
CH_KIND, CH_INDEX, CH_OFFSET, CH_GAIN, CH_LO, CH_C0, CH_C1, CH_C2 = range(8)
CHANNEL_ROWS = 8
# rows of the legs' table (`Mechanics.leg_table`), one column per leg: the tibia body (whose
# external force is the foot's contact force), the coxa body (the leg frame), the signs of
# the leg frame's three axes
LEG_TIBIA, LEG_COXA, LEG_SIGN = 0, 1, 2
LEG_ROWS = 5
# the leg frame's axes from the coxa's (y, x, z): `mechanics._LEG_AXES`
_AXES = (1, 0, 2)


@njit(cache=True)
def plain_counts(q: Array, cfrc_ext: Array, xmat: Array, legs: Array, channels: Array,
                 max_count: int, out: npt.NDArray[np.int64]) -> bool:
    """The counts of every pot (from the joint angles `q`) and every strain gage
    (from the feet's contact forces in MuJoCo's `cfrc_ext`, turned into each leg's frame by
    its coxa's `xmat` row, as `Mechanics.leg_frame_forces`) into `out`, per channel; an
    unwired channel reads mid-scale (its offset). False if a value is not finite (`out` then
    incomplete: the caller takes `Sensors.sample`, which says what is wrong)."""
    for ch in range(channels.shape[1]):
        kind = channels[CH_KIND, ch]
        if kind == POT:
            j = int(channels[CH_INDEX, ch])
            value = channels[CH_OFFSET, ch] + channels[CH_GAIN, ch] * (q[j] - channels[CH_LO, ch])
        elif kind == STRAIN:
            leg = int(channels[CH_INDEX, ch])
            b, r = int(legs[LEG_COXA, leg]), int(legs[LEG_TIBIA, leg])
            fx, fy, fz = cfrc_ext[r, 3], cfrc_ext[r, 4], cfrc_ext[r, 5]
            # (R^T f)[axis] * sign per leg-frame axis, as `mechanics._leg_frame`
            k = _AXES[0]
            lx = (fx * xmat[b, k] + fy * xmat[b, 3 + k] + fz * xmat[b, 6 + k]) * legs[LEG_SIGN, leg]
            k = _AXES[1]
            ly = (fx * xmat[b, k] + fy * xmat[b, 3 + k] + fz * xmat[b, 6 + k]) * legs[LEG_SIGN + 1, leg]
            k = _AXES[2]
            lz = (fx * xmat[b, k] + fy * xmat[b, 3 + k] + fz * xmat[b, 6 + k]) * legs[LEG_SIGN + 2, leg]
            value = (channels[CH_OFFSET, ch] + channels[CH_C0, ch] * lx + channels[CH_C1, ch] * ly
                     + channels[CH_C2, ch] * lz)
        else:
            value = channels[CH_OFFSET, ch]
        if not math.isfinite(value):
            return False
        out[ch] = quantise(value, max_count)
    return True


@njit(cache=True)
def quantise(value: float, max_count: int) -> int:
    """`Sensors._quantise` (floor(value + 0.5) clipped to 0..max_count) for a finite value,
    clipped before the conversion to an integer, which Python's unbounded floor needs not."""
    v = value + 0.5
    if v >= max_count:  # floor(v) >= max_count: max_count is whole
        return max_count
    if v < 1.0:  # floor(v) <= 0
        return 0
    return math.floor(v)
