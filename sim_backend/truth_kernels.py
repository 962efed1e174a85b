"""The plant's truth row, compiled (numba): the body pose, the joint state, the air and the feet in
one call (`SimHal._record_truth`).

Why: the row is a dozen small pieces (a pose from a quaternion, six slices, the pressures
reshaped, the feet's forces gathered), each a numpy call or a Python tuple of about a
microsecond, 30 us a row; here one call. MuJoCo's own functions (the body's velocity, the
contact forces) stay calls to MuJoCo, before this one.

The arithmetic is the code's it replaces (`mechanics._rpy`, `Pneumatics.joint_pressures_pa`),
the same operations in the same order, no fast-math; `math.atan2` and `math.asin` are the C
library's, as Python's are: the same bits (`tests/test_truth_kernels.py`).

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

# where each field of the row starts (`TruthLayout`'s order), the `starts` argument
BODY_POSE, BODY_VELOCITY, JOINT_ANGLES, JOINT_VELOCITIES, JOINT_TORQUES, CHAMBER_PRESSURES, \
    FOOT_FORCES = range(7)
FIELDS = ("body_pose", "body_velocity", "joint_angles", "joint_velocities", "joint_torques",
          "chamber_pressures", "foot_forces")


@njit(cache=True)
def rpy(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """`mechanics._rpy`: roll, pitch, yaw (Z-Y-X Tait-Bryan) of a unit quaternion, with the
    pitch's argument clipped to [-1, 1] as Python's max(-1.0, min(1.0, s)) does (NaN -> 1.0)."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = 2 * (w * y - z * x)
    s = s if s < 1.0 else 1.0  # min(1.0, s): s only if smaller
    s = s if s > -1.0 else -1.0  # max(-1.0, s): s only if larger
    pitch = math.asin(s)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


@njit(cache=True)
def truth_row(row: Array, starts: IntArray, tick: float, xpos: Array, xquat: Array, body: int,
              velocity: Array, q: Array, qd: Array, torque: Array, p: Array, p_atm: float,
              cfrc_ext: Array, tibiae: IntArray) -> None:
    """Fill `row` (its fields at `starts`) but the contacts: the tick; the pose of `body`
    (xpos, then roll, pitch, yaw of xquat); its velocity from MuJoCo's (angular, linear)
    `velocity` as (linear, angular); the joint angles, velocities and torques; the chambers'
    gauge pressures joint-major (extensor, flexor per joint, from `p`: extensors, then
    flexors); each foot's contact force, the force part of its tibia's `cfrc_ext` row."""
    row[0] = tick
    b = starts[BODY_POSE]
    row[b] = xpos[body, 0]
    row[b + 1] = xpos[body, 1]
    row[b + 2] = xpos[body, 2]
    roll, pitch, yaw = rpy(xquat[body, 0], xquat[body, 1], xquat[body, 2], xquat[body, 3])
    row[b + 3] = roll
    row[b + 4] = pitch
    row[b + 5] = yaw
    b = starts[BODY_VELOCITY]
    for i in range(3):
        row[b + i] = velocity[3 + i]
        row[b + 3 + i] = velocity[i]
    n = q.shape[0]
    a, v, t = starts[JOINT_ANGLES], starts[JOINT_VELOCITIES], starts[JOINT_TORQUES]
    for j in range(n):
        row[a + j] = q[j]
        row[v + j] = qd[j]
        row[t + j] = torque[j]
    b = starts[CHAMBER_PRESSURES]
    joints = p.shape[0] // 2
    for j in range(joints):
        row[b + 2 * j] = p[j] - p_atm
        row[b + 2 * j + 1] = p[joints + j] - p_atm
    b = starts[FOOT_FORCES]
    for leg in range(tibiae.shape[0]):
        r = tibiae[leg]
        row[b + 3 * leg] = cfrc_ext[r, 3]
        row[b + 3 * leg + 1] = cfrc_ext[r, 4]
        row[b + 3 * leg + 2] = cfrc_ext[r, 5]
