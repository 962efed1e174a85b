"""The HLC controller's two unit conversions a period, compiled (numba): pot counts -> joint
angles (`config.schema.RobotConfig.joint_angles`) and joint set-points -> JOINT_SETPOINTS
counts (`protocol.setpoints.counts_of`). Why: on 24 joints each is five or six numpy calls,
and in the lockstep simulator, where the plant and the LLC run between two HLC periods, a
numpy call on a cold cache costs several times its warm microsecond; one dispatch replaces
them. The arithmetic per joint is the reference's, in its order (no fastmath: no
contractions, no reordering), so the same bits: `tests/test_hlc_scenarios.py` holds them to it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]


@njit(cache=True)
def joint_angles(raw, channel, lo, span, full):  # type: ignore[no-untyped-def]
    """Per joint j: lo[j] + span[j] * raw[channel[j]] / full (`JointConfig.angle_of_counts`
    with span = hi - lo of its pot span)."""
    q = np.empty(channel.shape[0])
    for j in range(channel.shape[0]):
        q[j] = lo[j] + span[j] * raw[channel[j]] / full
    return q


@njit(cache=True)
def setpoint_counts(q, lo, hi, span, full, out):  # type: ignore[no-untyped-def]
    """`counts_of` into `out` (int64): rint((clip(q, lo, hi) - lo) / (hi - lo) * full) per
    joint. False if a set-point is not finite (`counts_of` raises there: int of a NaN)."""
    finite = True
    for j in range(q.shape[0]):
        x = min(max(q[j], lo[j]), hi[j])
        if not np.isfinite(x):
            finite = False
            out[j] = 0
        else:
            out[j] = np.int64(np.rint((x - lo[j]) / span[j] * full))
    return finite


def compile_now() -> None:
    """Compile (or load numba's cache of) both, with the argument types the controller passes."""
    one = np.zeros(1)
    joint_angles(one, np.zeros(1, dtype=np.intp), one, one, 4095.0)
    setpoint_counts(one, one, one, np.ones(1), 4095.0, np.empty(1, dtype=np.int64))
