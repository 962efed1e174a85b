"""The LLC's background step (`llc.control.background.BackgroundKinematics._compute`) in one
compiled call: pot counts -> joint angles, every leg's foot and Jacobian, every joint's moment
arm and its slope, and the feed-forward tau = -J^T F.

In Python the step was a dozen small numpy operations on 24-element arrays (the moment arm and
its slope), the chain kernel's call and a loop over the legs for -J^T F: some 40-50 us a PWM
period of the link thread, most of it call overhead. Here each part is the operation of the
code it replaces, in its order, with libm's cos and sin (numpy's own for float64 on this
machine, as `kinematics.linkage._geometry` relies on): the same bits, which
`tests/test_background_kernels.py` holds to the numpy and Python reference paths
(`Transmissions.moment_arm_and_slope`, `LegKinematics.solve`, `FootForceFeedforward.torques`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache
from kinematics import chain_kernel

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]


@njit(cache=True)
def arm_and_slope(q, lo, hi, offset, k2_plus_1, two_k, crank_k, k, arm, slope):  # type: ignore[no-untyped-def]
    """`Transmissions.moment_arm_and_slope` per joint into `arm` and `slope`: numpy's
    maximum/minimum (NaN propagates), then r = a k sin / l and
    dr/dq = a k (l^2 cos - k sin sin) / (l^2 l), times 1.0 inside the range and 0.0 beyond it
    (numpy's multiplication by the bool mask, which keeps the sign of a zero)."""
    for j in range(q.shape[0]):
        x = q[j]
        t = x if (x >= lo[j] or x != x) else lo[j]
        t = t if (t <= hi[j] or t != t) else hi[j]
        th = t + offset[j]
        cos, sin = math.cos(th), math.sin(th)
        ell2 = k2_plus_1 - two_k * cos
        ell = math.sqrt(ell2)
        arm[j] = crank_k[j] * sin / ell
        s = crank_k[j] * (ell2 * cos - k * sin * sin) / (ell2 * ell)
        slope[j] = s * (1.0 if (x >= lo[j] and x <= hi[j]) else 0.0)


@njit(cache=True)
def feedforward(jac, joints, forces, tau):  # type: ignore[no-untyped-def]
    """`FootForceFeedforward.torques` into `tau` (zeroed here): tau_j = -(jx fx + jy fy + jz fz)
    per leg joint, a leg with F exactly 0 (not in stance) left at 0.0."""
    tau[:] = 0.0
    for leg in range(joints.shape[0]):
        fx, fy, fz = forces[3 * leg], forces[3 * leg + 1], forces[3 * leg + 2]
        if fx == 0.0 and fy == 0.0 and fz == 0.0:
            continue
        n = 0
        while n < joints.shape[1] and joints[leg, n] >= 0:
            tau[joints[leg, n]] = -(jac[leg, 0, n] * fx + jac[leg, 1, n] * fy + jac[leg, 2, n] * fz)
            n += 1


@njit(cache=True)
def step(counts, q, chain, geom, linkage, scalars, forces, out):  # type: ignore[no-untyped-def]
    """The whole step, in one call (a compiled call costs about 0.5 us an argument, so the
    constants come packed: `pack`): the angles, then feet and Jacobians as
    `chain_kernel.all_legs`, then `arm_and_slope`, then `feedforward` with the flat forces
    (3 per leg). With `counts` (the raw ADC frame, float64, by channel) non-empty, `q` is
    written first, as `BackgroundKinematics.angles` maps the pots (min + count x rad per
    count); else `q` is the angles given. `out` (`layout`): feet (legs, 3), Jacobians
    (legs, 3, max joints; zero past a leg's joints), r, dr/dq and tau_ff (joints each)."""
    joints, slots = chain[0], chain[1]
    legs, width, n = joints.shape[0], joints.shape[1], q.shape[0]
    if counts.shape[0] > 0:
        for j in range(n):
            q[j] = linkage[5, j] + counts[int(linkage[4, j])] * linkage[6, j]
    feet = out[: 3 * legs].reshape((legs, 3))
    at = 3 * legs
    jac = out[at: at + 3 * legs * width].reshape((legs, 3, width))
    at += 3 * legs * width
    arm, slope, tau = out[at: at + n], out[at + n: at + 2 * n], out[at + 2 * n: at + 3 * n]
    jac[:] = 0.0
    chain_kernel.all_legs(q, joints, slots, geom, feet, jac)
    arm_and_slope(q, linkage[0], linkage[1], linkage[2], scalars[0], scalars[1], linkage[3],
                  scalars[2], arm, slope)
    feedforward(jac, joints, forces, tau)


def layout(legs: int, width: int, joints: int) -> tuple[slice, slice, slice, slice, slice]:
    """Where `step` writes each output in `out`: feet, Jacobians, r, dr/dq, tau_ff."""
    at = 3 * legs
    jac = slice(at, at + 3 * legs * width)
    at = jac.stop
    return (slice(0, 3 * legs), jac, slice(at, at + joints), slice(at + joints, at + 2 * joints),
            slice(at + 2 * joints, at + 3 * joints))


def pack(joints: npt.NDArray[np.int64], slots: npt.NDArray[np.int64],
         slope_constants: tuple[Array, Array, Array, float, float, Array, float],
         channels: npt.NDArray[np.intp], min_rad: Array, rad_per_count: Array) -> tuple[Any, Any, Any]:
    """`step`'s packed constants: the chain (2, legs, max joints: joints, slots), the
    per-joint linkage and pot rows (7, joints: min, max, offset, a k, channel, pot min, rad per
    count) and the scalars (1 + k^2, 2 k, k). The channel is exact as a float64."""
    lo, hi, offset, k2_plus_1, two_k, crank_k, k = slope_constants
    chain = np.ascontiguousarray(np.stack([joints, slots]), dtype=np.int64)
    linkage = np.ascontiguousarray(np.stack([lo, hi, offset, crank_k, channels.astype(np.float64),
                                             min_rad, rad_per_count]), dtype=np.float64)
    return chain, linkage, np.array([k2_plus_1, two_k, k], dtype=np.float64)
