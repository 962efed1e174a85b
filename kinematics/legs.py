"""Forward kinematics and foot Jacobians of Robot 3's legs (`kinematics.geometry`'s chain).

For leg l with joint angles q_l (its joints of the config's table, in chain order):

    p_l(q_l) = foot centre in the body frame (m)       J_l(q_l) = dp_l / dq_l   (3 x n_l, m/rad)

The foot centre is the centre of the foot sphere, where the MJCF's site `<leg>_foot` sits (the
simulator's `Mechanics.foot_positions` reads those sites); the point that touches level
ground is `FOOT_RADIUS_M` below it. The foot is a point contact (the seed's "unactuated
ankle", section 3.1), so for a foot force the Jacobian's translational part is all there is:
the work of joint torques tau through dq equals the work of the foot force through
dp = J dq, tau = J^T F (F the force the foot exerts, see `llc.control.background` for the
sign the LLC uses).

The chain, in the coxa's frame after the body-coxa joints (gamma about -side z, beta about y,
alpha about side z, applied in that order, each about the axis as turned by the previous
ones; a leg without some of them has them at 0): the femur rises at e = ctf - FEMUR_OFFSET_RAD
above the horizontal and the tibia at e - ft, both in the coxa's y-z plane, so

    p_coxa = (0, side u, w),   u = femur cos e + tibia cos(e - ft),
                               w = -coxa + femur sin e + tibia sin(e - ft)
    p = shoulder + Rz(-side gamma) Ry(beta) Rz(side alpha) p_coxa

The core (`LegKinematics.solve`) is plain float arithmetic, leg by leg, and returns tuples:
with five hinges about principal axes it is cheaper than numpy on arrays of six (whose every
operation costs about a microsecond), needs no matrix products (np.matmul on small matrices
calls BLAS, whose worker thread then spins on the other core, as `sim_backend.mechanics`
measured), and its tuples are what the LLC's background work publishes. The numpy methods
wrap it. Legs are indexed in config order (L1, R1, L2, R2, L3, R3 for the shipped table); a
leg's joints in chain order (`JOINT_KINDS`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from kinematics import chain_kernel
from kinematics.geometry import FEMUR_OFFSET_RAD, JOINT_KINDS, leg_geometry, leg_joints, side_of

if TYPE_CHECKING:
    from config.schema import Robot3Config, RobotConfig

Array = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]
Rows = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]  # 3 x n_l

_G, _B, _A, _C, _F = range(len(JOINT_KINDS))  # slots: gamma, beta, alpha, ctf, ft


class LegKinematics:
    """Foot positions and Jacobians of every leg of a config's joint table."""

    def __init__(self, robot: RobotConfig) -> None:
        legs = leg_joints(robot)
        index = {j.name: i for i, j in enumerate(robot.joints)}
        self.legs: tuple[str, ...] = tuple(leg for leg, _ in legs)
        self.kinds: tuple[tuple[str, ...], ...] = tuple(tuple(kinds) for _, kinds in legs)
        # config joint index of each leg's joints, in chain order
        self.joint_index: tuple[tuple[int, ...], ...] = tuple(
            tuple(index[f"{leg}.{k}"] for k in kinds) for leg, kinds in legs)
        self.slots: tuple[tuple[int, ...], ...] = tuple(
            tuple(JOINT_KINDS.index(k) for k in kinds) for kinds in self.kinds)
        self.n_joints = len(robot.joints)
        self._leg_no = {leg: i for i, leg in enumerate(self.legs)}
        self._params: tuple[_Leg, ...] = tuple(
            _Leg.of(leg, joints, slots)
            for leg, joints, slots in zip(self.legs, self.joint_index, self.slots, strict=True))
        self._padded_chains()
        self.feet_and_jacobians(np.zeros(self.n_joints))  # compile (or load the cache) here

    def _padded_chains(self) -> None:
        """The legs' chains as arrays for `chain_kernel.all_legs` (`feet_and_jacobians`)."""
        width = max(len(ix) for ix in self.joint_index)
        legs = len(self.legs)
        self._pad_joints = np.full((legs, width), -1, dtype=np.int64)
        self._pad_slots = np.zeros((legs, width), dtype=np.int64)
        self._pad_geom = np.empty((legs, 6))
        for i, (ix, leg) in enumerate(zip(self.joint_index, self.legs, strict=True)):
            self._pad_joints[i, : len(ix)] = ix
            slots, geom = self.chain_constants(leg)
            self._pad_slots[i, : len(slots)] = slots
            self._pad_geom[i] = geom
        self.max_leg_joints = width

    def padded_chains(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], Array]:
        """(joints, slots, geometry) of every leg as `chain_kernel.all_legs` takes them, for a
        compiled caller of its own (`llc.control.background_kernels`)."""
        return self._pad_joints, self._pad_slots, self._pad_geom

    @classmethod
    def from_config(cls, cfg: Robot3Config | RobotConfig) -> LegKinematics:
        from config.schema import Robot3Config

        return cls(cfg.robot if isinstance(cfg, Robot3Config) else cfg)

    # ---- all legs at once (the LLC's background work) ----------------------------------------
    def solve(self, q: Sequence[float]) -> tuple[tuple[Vec3, ...], tuple[Rows, ...]]:
        """(feet, jacobians) at config-order angles `q` (n_joints floats, rad): per leg the
        foot centre (x, y, z) in the body frame (m) and the Jacobian as 3 row tuples of n_l
        (m/rad). Plain floats, one pass."""
        if len(q) != self.n_joints:
            raise ValueError(f"q must have {self.n_joints} angles, got {len(q)}")
        # the compiled pass (the float chain's bits), as tuples: the LLC's tick reads them
        feet_a, jac_a = self.feet_and_jacobians(q)
        feet: tuple[Vec3, ...] = tuple((f[0], f[1], f[2]) for f in feet_a.tolist())
        jacs: tuple[Rows, ...] = tuple(
            (tuple(rows[0][:len(slots)]), tuple(rows[1][:len(slots)]), tuple(rows[2][:len(slots)]))
            for rows, slots in zip(jac_a.tolist(), self.slots, strict=True))
        return feet, jacs

    def feet_and_jacobians(self, q: npt.ArrayLike) -> tuple[Array, Array]:
        """`solve` as arrays, in one compiled call (`chain_kernel.all_legs`, the same bits):
        (legs, 3) foot centres and (legs, 3, max_leg_joints) Jacobians, a leg's columns past its
        own joints zero."""
        qa = np.ascontiguousarray(q, dtype=np.float64)
        if qa.shape != (self.n_joints,):
            raise ValueError(f"q must have {self.n_joints} angles, got shape {qa.shape}")
        feet = np.empty((len(self.legs), 3))
        jac = np.zeros((len(self.legs), 3, self.max_leg_joints))
        chain_kernel.all_legs(qa, self._pad_joints, self._pad_slots, self._pad_geom, feet, jac)
        return feet, jac

    def foot_positions(self, q: npt.ArrayLike) -> Array:
        """(legs, 3) foot centres in the body frame (m) at config-order angles `q`."""
        return np.array(self.solve(_floats(q))[0], dtype=np.float64)

    def jacobians(self, q: npt.ArrayLike) -> tuple[Array, ...]:
        """Each leg's 3 x n_l foot Jacobian (m/rad, body frame) at config-order angles `q`."""
        return tuple(np.array(rows, dtype=np.float64) for rows in self.solve(_floats(q))[1])

    # ---- one leg -------------------------------------------------------------------------------
    def leg_index(self, leg: str) -> int:
        try:
            return self._leg_no[leg]
        except KeyError:
            raise ValueError(f"leg {leg!r} is not in the joint table {self.legs}") from None

    def chain_constants(self, leg: str) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """Leg `leg`'s chain as numbers, for a compiled copy of it (`hlc.ik.compiled`): each
        joint's slot, and (side, shoulder x, signed shoulder y, coxa, femur, tibia) in m."""
        p = self._params[self.leg_index(leg)]
        return p.slots, (p.s, p.sx, p.sy, p.coxa, p.femur, p.tibia)

    def _one(self, leg: str, q_leg: npt.ArrayLike) -> tuple[Vec3, Rows]:
        i = self.leg_index(leg)
        ql = _floats(q_leg)
        if len(ql) != len(self.slots[i]):
            raise ValueError(f"leg {leg} has {len(self.slots[i])} joints {self.kinds[i]}, got {len(ql)}")
        return self._params[i].solve(ql, own=True)

    def forward(self, leg: str, q_leg: npt.ArrayLike) -> Array:
        """Leg `leg`'s foot centre (3,) in the body frame from its own joint angles (chain order)."""
        return np.array(self._one(leg, q_leg)[0], dtype=np.float64)

    def jacobian(self, leg: str, q_leg: npt.ArrayLike) -> Array:
        """Leg `leg`'s 3 x n_l foot Jacobian (m/rad, body frame) from its own joint angles."""
        return np.array(self._one(leg, q_leg)[1], dtype=np.float64)

    def batch(self, leg: str, q_leg: npt.ArrayLike) -> tuple[Array, Array]:
        """Leg `leg`'s feet (P, 3) and Jacobians (P, 3, n_l) at P configurations (P, n_l) of its
        own angles, vectorised (the IK network's training evaluates thousands at once)."""
        i = self.leg_index(leg)
        q = np.asarray(q_leg, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != len(self.slots[i]):
            raise ValueError(f"leg {leg} has {len(self.slots[i])} joints {self.kinds[i]}, "
                             f"expected (P, {len(self.slots[i])}) angles, got shape {q.shape}")
        return self._params[i].batch(q)


def _floats(q: npt.ArrayLike) -> list[float]:
    result: list[float] = np.asarray(q, dtype=np.float64).reshape(-1).tolist()
    return result


class _Leg:
    """One leg's constants and its chain (see the module doc for the formulas)."""

    __slots__ = ("coxa", "femur", "joints", "name", "s", "slots", "sx", "sy", "tibia")

    def __init__(self, name: str, s: float, sx: float, sy: float, coxa: float, femur: float,
                 tibia: float, joints: tuple[int, ...], slots: tuple[int, ...]) -> None:
        self.name, self.s, self.sx, self.sy = name, s, sx, sy
        self.coxa, self.femur, self.tibia = coxa, femur, tibia
        self.joints, self.slots = joints, slots

    @classmethod
    def of(cls, leg: str, joints: tuple[int, ...], slots: tuple[int, ...]) -> _Leg:
        g = leg_geometry(leg)
        s = side_of(leg)
        return cls(leg, s, g.shoulder_x_m, s * g.shoulder_y_m, g.coxa_m, g.femur_m, g.tibia_m,
                   joints, slots)

    def solve(self, q: Sequence[float], own: bool = False) -> tuple[Vec3, Rows]:
        """Foot centre and Jacobian rows from config-order `q` (or the leg's own angles)."""
        ang: list[Any] = [0.0] * 5
        for n, (j, k) in enumerate(zip(self.joints, self.slots, strict=True)):
            ang[k] = q[n] if own else q[j]
        return self.chain(ang, math.cos, math.sin)

    def chain(self, ang: list[Any], cos: Callable[[Any], Any], sin: Callable[[Any], Any]) -> tuple[Any, Any]:
        """The chain of the module doc on the five slot angles `ang`: floats with math's cos and
        sin (the real-time path), or arrays of many configurations with numpy's (`batch`)."""
        s = self.s
        femur, tibia = self.femur, self.tibia
        e = ang[_C] - FEMUR_OFFSET_RAD  # femur elevation
        t = e - ang[_F]  # tibia elevation
        ce, se, ct, st = cos(e), sin(e), cos(t), sin(t)
        u = femur * ce + tibia * ct  # outward reach in the leg plane
        h = femur * se + tibia * st  # height above the coxa's end
        # rotation angles about z, y, z of the body-coxa joints
        g, b, a = -s * ang[_G], ang[_B], s * ang[_A]
        cg, sg, cb, sb, ca, sa = cos(g), sin(g), cos(b), sin(b), cos(a), sin(a)

        def rotate(vy: float, vz: float) -> Vec3:
            """Rz(g) Ry(b) Rz(a) (0, vy, vz): a vector of the leg plane in the body frame."""
            x1, y1 = -sa * vy, ca * vy
            x2, z2 = cb * x1 + sb * vz, cb * vz - sb * x1
            return cg * x2 - sg * y1, sg * x2 + cg * y1, z2

        rx, ry, rz = rotate(s * u, h - self.coxa)  # shoulder -> foot
        cols: list[Vec3] = []
        for k in self.slots:
            if k == _G:  # (0, 0, -s) x r
                cols.append((s * ry, -s * rx, 0.0))
            elif k == _B:  # (-sin g, cos g, 0) x r
                cols.append((cg * rz, sg * rz, -sg * ry - cg * rx))
            elif k == _A:  # s (sin b cos g, sin b sin g, cos b) x r
                ax, ay, az = s * sb * cg, s * sb * sg, s * cb
                cols.append((ay * rz - az * ry, az * rx - ax * rz, ax * ry - ay * rx))
            elif k == _C:  # d(s u, h)/d ctf = (-s h, u)
                cols.append(rotate(-s * h, u))
            else:  # d(s u, h)/d ft = (s tibia sin t, -tibia cos t)
                cols.append(rotate(s * tibia * st, -tibia * ct))
        rows = (tuple(c[0] for c in cols), tuple(c[1] for c in cols), tuple(c[2] for c in cols))
        return (self.sx + rx, self.sy + ry, rz), rows

    def batch(self, q: Array) -> tuple[Array, Array]:
        """Feet (P, 3) and Jacobians (P, 3, n_l) of P configurations of the leg's own angles
        (P, n_l): the same chain on numpy arrays, for offline work over many points."""
        ang: list[Any] = [np.zeros(len(q))] * 5
        for n, k in enumerate(self.slots):
            ang[k] = q[:, n]
        foot, rows = self.chain(ang, np.cos, np.sin)
        shape = (len(q),)
        feet = np.stack([np.broadcast_to(v, shape) for v in foot], axis=1)
        jac = np.stack([np.stack([np.broadcast_to(v, shape) for v in row], axis=1) for row in rows], axis=1)
        return feet, jac
