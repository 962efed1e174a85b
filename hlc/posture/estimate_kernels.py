"""The somatosensory estimate of `hlc.posture.estimate`, compiled (numba); that module's
docstring is the method. Why: a least-squares plane and a planar rigid fit over six feet are a
few dozen numpy calls on 3- to 6-element arrays a period, where the calls are the cost. The plane's
3 x 3 solve is LAPACK's, as numpy's; the sums run in index order, so an estimate may differ from
the numpy code in the last bits (the posture tests hold it to the truth of known poses).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]


@njit(cache=True)
def heading_rotation(roll: float, pitch: float) -> Array:
    """C_h = Ry(pitch) Rx(roll): body-frame vectors to the heading frame (3 x 3)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    out = np.empty((3, 3))
    out[0, 0], out[0, 1], out[0, 2] = cp, sp * sr, sp * cr
    out[1, 0], out[1, 1], out[1, 2] = 0.0, cr, -sr
    out[2, 0], out[2, 1], out[2, 2] = -sp, cp * sr, cp * cr
    return out


@njit(cache=True)
def estimate(feet, stance, reference_xy, prev_roll, prev_pitch, prev_height, fit):  # type: ignore[no-untyped-def]
    """(x, y, height, roll, pitch, yaw, plane_ok, heading-frame feet): the stance feet's plane
    (three or more feet, else the previous roll, pitch and height), then the planar rigid fit of
    the `fit` feet (all if fewer than two) to `reference_xy`."""
    legs = feet.shape[0]
    plane_ok = False
    a = b = 0.0
    count = 0
    for i in range(legs):
        if stance[i]:
            count += 1
    if count >= 3:
        sxx = sxy = syy = sx = sy = sxz = syz = sz = 0.0
        for i in range(legs):
            if stance[i]:
                x, y, z = feet[i, 0], feet[i, 1], feet[i, 2]
                sxx += x * x
                sxy += x * y
                syy += y * y
                sx += x
                sy += y
                sxz += x * z
                syz += y * z
                sz += z
        normal = np.array(((sxx, sxy, sx), (sxy, syy, sy), (sx, sy, float(count))))
        rhs = np.array((sxz, syz, sz))
        plane_ok = True
        try:
            sol = np.linalg.solve(normal, rhs)
            a, b = sol[0], sol[1]
        except Exception:  # collinear stance feet: numba raises a plain exception
            plane_ok = False
    if plane_ok:
        # u = (-a, -b, 1) / |.|: roll = atan2(u_y, u_z), pitch = atan2(-u_x, hypot(u_y, u_z))
        roll = math.atan2(-b, 1.0)
        pitch = math.atan2(a, math.hypot(b, 1.0))
    else:
        roll, pitch = prev_roll, prev_pitch
    ch = heading_rotation(roll, pitch)
    level = np.empty((legs, 3))
    for i in range(legs):
        for r in range(3):
            level[i, r] = feet[i, 0] * ch[r, 0] + feet[i, 1] * ch[r, 1] + feet[i, 2] * ch[r, 2]
    if plane_ok:
        depth = 0.0
        for i in range(legs):
            if stance[i]:
                depth += level[i, 2]
        height = -depth / count
    else:
        height = prev_height
    chosen = fit.copy()
    if chosen.sum() < 2:
        chosen[:] = True
    k = 0
    px = py = rx = ry = 0.0
    for i in range(legs):
        if chosen[i]:
            k += 1
            px += level[i, 0]
            py += level[i, 1]
            rx += reference_xy[i, 0]
            ry += reference_xy[i, 1]
    px, py, rx, ry = px / k, py / k, rx / k, ry / k
    cross = dot = 0.0
    for i in range(legs):
        if chosen[i]:
            ptx, pty = level[i, 0] - px, level[i, 1] - py
            rtx, rty = reference_xy[i, 0] - rx, reference_xy[i, 1] - ry
            cross += ptx * rty - pty * rtx
            dot += ptx * rtx + pty * rty
    yaw = math.atan2(cross, dot)
    cy, sy_ = math.cos(yaw), math.sin(yaw)
    tx = rx - (cy * px - sy_ * py)
    ty = ry - (sy_ * px + cy * py)
    return tx, ty, height, roll, pitch, yaw, plane_ok, level
