"""JOINT_SETPOINTS' scale: a joint's set-point as a 12-bit fraction of its range, both ways.

0 is the joint's `min_rad`, 4095 its `max_rad`, linear in between (the catalog's field); the
HLC encodes with `counts_of`, the LLC decodes with `angle_of`. A set-point outside the range
is clipped into it first: the field cannot say more.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FULL_SCALE = 4095  # the U12 field's top


def counts_of(q: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike) -> tuple[int, ...]:
    """Set-points (rad) of every joint, ranges `lo`..`hi`, as the field's counts (nearest)."""
    lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    frac = (np.clip(np.asarray(q, dtype=np.float64), lo_a, hi_a) - lo_a) / (hi_a - lo_a)
    return tuple(int(c) for c in np.rint(frac * float(FULL_SCALE)))


def angle_of(count: int, lo: float, hi: float) -> float:
    """The set-point (rad) a count stands for, for a joint of range `lo`..`hi`."""
    return lo + (hi - lo) * count / float(FULL_SCALE)
