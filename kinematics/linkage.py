"""Joint transmissions (the cylinder linkages): how each joint's cylinder length, and so its
piston position and moment arm, follows from the joint angle. Vectorised over all joints
(numpy arrays). Robot description, shared by the simulator's plant (`sim_backend.pneumatics`)
and the LLC's background work
(`llc.control.background`); no MuJoCo, no simulator.

Linkage model (this project's choice; the seed gives no linkage drawings). The cylinder is
pinned at two points: on a crank of radius a fixed to the distal segment, and on the proximal
segment at distance b = k a from the joint axis (k = BASE_TO_CRANK = 4, a typical clevis
layout). With theta the angle between the two radii (the law of cosines),

    cylinder length   L(theta) = a l(theta),   l(theta) = sqrt(1 + k^2 - 2 k cos theta)
    moment arm        r(theta) = dL/dtheta = a k sin(theta) / l(theta)

r is largest where the cylinder is perpendicular to the crank, cos theta = 1/k; the joint
angle q maps to theta = theta_c + (q - q_mid) with theta_c = arccos(1/k) = 75.5 deg and q_mid
the middle of the joint's range, so the moment arm peaks at mid-range and falls off towards
the ends (for the widest range, 120 deg, to 0.35 of its peak at the low end and 0.59 at
the high end; every configured
range keeps theta inside (0, pi), so r > 0). a is chosen so that the joint's whole range
uses the stroke less a `margin` fraction at each end:

    a (l(theta_max) - l(theta_min)) = (1 - 2 margin) stroke

and the piston position (extension from fully retracted, 0..stroke) is
x(q) = margin stroke + L(theta(q)) - L(theta_min), increasing with q: the extensor chamber
(cap side, pressure extends) drives q up, the flexor drives it down. Beyond the joint range
the geometry is held at the limit (the mechanics' joint limits stop the joint).

Sign convention: positive force extends the cylinder, positive torque increases q, and
torque = force x r(q) exactly (virtual work: F dx = F r dq).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache
from config.schema import JointConfig

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]


BASE_TO_CRANK = 4.0  # k = b / a


class Transmissions:
    """The linkage of every joint, in arrays indexed by joint."""

    def __init__(self, joints: Sequence[JointConfig], margin: float) -> None:
        k = BASE_TO_CRANK
        lo = np.array([j.min_rad for j in joints])
        hi = np.array([j.max_rad for j in joints])
        self.stroke_m: Array = np.array([j.cylinder.stroke_m for j in joints])
        self.min_rad: Array = lo
        self.max_rad: Array = hi
        self.mid_rad: Array = (lo + hi) / 2.0
        self.theta_c = math.acos(1.0 / k)
        th_lo = self.theta_c - (hi - lo) / 2.0
        th_hi = self.theta_c + (hi - lo) / 2.0
        if np.any(th_lo <= 0.0) or np.any(th_hi >= math.pi):
            raise ValueError("a joint range is too wide for the cylinder linkage (over about 150 deg)")
        usable = (1.0 - 2.0 * margin) * self.stroke_m
        self.crank_m: Array = usable / (self._l(th_hi) - self._l(th_lo))
        self.l_min_m: Array = self.crank_m * self._l(th_lo)
        self.margin_m: Array = margin * self.stroke_m
        self._offset: Array = self.theta_c - self.mid_rad
        self._k2_plus_1 = 1.0 + k * k
        self._two_k = 2.0 * k
        self._x0: Array = self.margin_m - self.l_min_m
        self._crank_k: Array = self.crank_m * k
        self._scratch: Array = self.mid_rad.copy()  # moment_arm_at's angles
        self.geometry(self.mid_rad)  # compile (or load numba's cache) here, not in a tick

    @staticmethod
    def _l(theta: Array) -> Array:
        k = BASE_TO_CRANK
        result: Array = np.sqrt(1.0 + k * k - 2.0 * k * np.cos(theta))
        return result

    def theta(self, q: Array) -> Array:
        result: Array = np.minimum(np.maximum(q, self.min_rad), self.max_rad) + self._offset
        return result

    def piston_position(self, q: Array) -> Array:
        """Piston extension from fully retracted (m), 0..stroke, per joint."""
        return self.geometry(q)[0]

    def moment_arm(self, q: Array) -> Array:
        """dx/dq (m per rad), positive, per joint."""
        return self.geometry(q)[1]

    def geometry(self, q: Array, x: Array | None = None, arm: Array | None = None) -> tuple[Array, Array]:
        """(piston position, moment arm) with one pass of the trigonometry (the tick path:
        compiled, `_geometry`), into `x` and `arm` if given (float64, one per joint)."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        if x is None:
            x = np.empty(q.shape[0])
        if arm is None:
            arm = np.empty(q.shape[0])
        _geometry(q, self.min_rad, self.max_rad, self._offset, self._k2_plus_1, self._two_k,
                  self.crank_m, self._x0, self._crank_k, x, arm)
        return x, arm

    def moment_arm_at(self, joint: int, angle: float) -> float:
        """r of joint `joint` at `angle` (m), the others at mid-range: `geometry`'s value bit for
        bit (a `SpringLaw` moment arm for tools and studies that run the law on the plant's own
        linkage; one vectorised evaluation per call, a few µs, so not for the LLC's tick, which
        reads `llc.control.background`'s table). Not thread-safe: one scratch vector."""
        q = self._scratch
        q[:] = self.mid_rad
        q[joint] = angle
        return float(self.geometry(q)[1][joint])

    def slope_constants(self) -> tuple[Array, Array, Array, float, float, Array, float]:
        """(min, max, offset, 1 + k^2, 2 k, a k, k): what `moment_arm_and_slope` computes from,
        for its compiled copy (`llc.control.background_kernels.arm_and_slope`)."""
        return (self.min_rad, self.max_rad, self._offset, self._k2_plus_1, self._two_k, self._crank_k,
                BASE_TO_CRANK)

    def moment_arm_and_slope(self, q: Array) -> tuple[Array, Array]:
        """(r, dr/dq) per joint, one pass of the trigonometry; r is `geometry`'s, bit for bit.

        dr/dq = a k (l^2 cos theta - k sin^2 theta) / l^3 (m per rad^2) inside the joint range,
        0 beyond it (where the geometry is held at the limit). Not in the plant's path: the
        LLC's background work publishes both so that the tick can correct r to its newer
        angle to first order."""
        th = self.theta(q)
        cos, sin = np.cos(th), np.sin(th)
        ell2 = self._k2_plus_1 - self._two_k * cos
        ell = np.sqrt(ell2)
        arm: Array = self._crank_k * sin / ell
        slope: Array = self._crank_k * (ell2 * cos - BASE_TO_CRANK * sin * sin) / (ell2 * ell)
        slope *= (q >= self.min_rad) & (q <= self.max_rad)
        return arm, slope


@njit(cache=True)
def _geometry(q: Array, lo: Array, hi: Array, offset: Array, k2_plus_1: float, two_k: float,
              crank: Array, x0: Array, crank_k: Array, x: Array, arm: Array) -> None:
    """`Transmissions.geometry` per joint into `x` and `arm`: theta = clip(q) + offset,
    l = sqrt(1 + k^2 - 2 k cos theta), x = a l + x0, r = a k sin(theta) / l. Compiled because
    the plant calls it every millisecond and numpy on 24 elements is a dozen calls; the
    operations are numpy's, in its order, with libm's cos and sin (numpy's own on this
    machine's float64, to the bit: `tests/test_pneumatics.py` holds the plant's hashes)."""
    for j in range(q.shape[0]):
        th = min(max(q[j], lo[j]), hi[j]) + offset[j]
        ell = math.sqrt(k2_plus_1 - two_k * math.cos(th))
        x[j] = crank[j] * ell + x0[j]
        arm[j] = crank_k[j] * math.sin(th) / ell
