"""A leg's chain (`kinematics.legs`: foot centre and Jacobian) compiled (numba), on floats:
`_Leg.chain`'s operations in its order with libm's cos and sin, so the same bits as the float
path (`tests/test_kinematics.py` checks it). The IK's compiled solves call `chain`; the HLC's
estimate calls `all_legs` once a period (six legs in one call, where the Python chain took
some 8 us a leg)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache
from kinematics.geometry import FEMUR_OFFSET_RAD

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]
_G, _B, _A, _C, _F = 0, 1, 2, 3, 4  # the chain's slots (kinematics.legs)


@njit(cache=True)
def chain(q, slots, geom, foot, jac):  # type: ignore[no-untyped-def]
    """Foot centre (3,) and Jacobian (3, n) of a leg at its own angles `q` (n,), written into
    `foot` and `jac`. `slots`: each joint's chain slot; `geom`: (side, shoulder x, shoulder y
    (signed), coxa, femur, tibia)."""
    s, sx, sy, coxa, femur, tibia = geom[0], geom[1], geom[2], geom[3], geom[4], geom[5]
    ang = np.zeros(5)
    for n in range(len(slots)):
        ang[slots[n]] = q[n]
    e = ang[_C] - FEMUR_OFFSET_RAD
    t = e - ang[_F]
    ce, se, ct, st = math.cos(e), math.sin(e), math.cos(t), math.sin(t)
    u = femur * ce + tibia * ct
    h = femur * se + tibia * st
    g, b, a = -s * ang[_G], ang[_B], s * ang[_A]
    cg, sg, cb, sb, ca, sa = math.cos(g), math.sin(g), math.cos(b), math.sin(b), math.cos(a), math.sin(a)
    vy, vz = s * u, h - coxa
    x1, y1 = -sa * vy, ca * vy
    x2, z2 = cb * x1 + sb * vz, cb * vz - sb * x1
    rx, ry, rz = cg * x2 - sg * y1, sg * x2 + cg * y1, z2
    for n in range(len(slots)):
        k = slots[n]
        if k == _G:
            cx, cy, cz = s * ry, -s * rx, 0.0
        elif k == _B:
            cx, cy, cz = cg * rz, sg * rz, -sg * ry - cg * rx
        elif k == _A:
            ax, ay, az = s * sb * cg, s * sb * sg, s * cb
            cx, cy, cz = ay * rz - az * ry, az * rx - ax * rz, ax * ry - ay * rx
        else:
            if k == _C:
                wy, wz = -s * h, u
            else:
                wy, wz = s * tibia * st, -tibia * ct
            x1, y1 = -sa * wy, ca * wy
            x2, z2 = cb * x1 + sb * wz, cb * wz - sb * x1
            cx, cy, cz = cg * x2 - sg * y1, sg * x2 + cg * y1, z2
        jac[0, n], jac[1, n], jac[2, n] = cx, cy, cz
    foot[0], foot[1], foot[2] = sx + rx, sy + ry, rz


@njit(cache=True)
def all_legs(q, joints, slots, geom, feet, jac):  # type: ignore[no-untyped-def]
    """Every leg's foot centre into `feet` (legs, 3) and Jacobian into `jac` (legs, 3, max
    joints; a leg's columns beyond its joints untouched) at config-order angles `q`. `joints`
    (legs, max joints) each leg's config indices, -1 past its last; `slots` the same shape,
    the joints' chain slots; `geom` (legs, 6) as `chain`."""
    for leg in range(joints.shape[0]):
        n = 0
        while n < joints.shape[1] and joints[leg, n] >= 0:
            n += 1
        q_leg = np.empty(n)
        for i in range(n):
            q_leg[i] = q[joints[leg, i]]
        foot = np.empty(3)
        rows = np.empty((3, n))
        chain(q_leg, slots[leg, :n], geom[leg], foot, rows)
        for r in range(3):
            feet[leg, r] = foot[r]
            for i in range(n):
                jac[leg, r, i] = rows[r, i]
