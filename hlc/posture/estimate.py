"""The somatosensory body estimate (seed section 3.2): body pose from the feet alone.

Frames. Body frame: `kinematics.legs` (+x forward, +y left, +z up, origin at the body centre).
Heading frame: the body frame turned by roll and pitch back to level, z up along gravity (the
seed's C_N1 without its yaw, Eq. 11): p = C_h W with C_h = Ry(pitch) Rx(roll). World frame:
the reference foothold frame, level, in which the body sits at (x, y) with yaw psi, so a
world point q and its heading-frame coordinates p satisfy q = Rz(psi) p + (x, y, .).

From the joint angles, through each leg's forward kinematics, the foot centres W_l in the
body frame; then, as the seed describes:

- roll and pitch from the support plane: the least-squares plane z = a x + b y + c through the
  stance feet (a 3x3 normal-equation solve; any 3..6 stance legs), whose upward normal in the
  body frame is u = (-a, -b, 1)/|.| = C_1N e_z = (-sin pitch, sin roll cos pitch,
  cos roll cos pitch), so roll = atan2(u_y, u_z), pitch = atan2(-u_x, hypot(u_y, u_z));
- height as the mean of -z of the stance feet in the heading frame (of the foot centres: the
  body origin's height above the plane through the foot-sphere centres; the ground is
  FOOT_RADIUS_M lower);
- x, y and yaw from ALL feet regardless of state ("average the x, y and yaw locations of all
  the feet"), relative to a reference foothold set r_l (world xy, default: the standing
  pose's feet): the least-squares planar rigid fit r_l ~ Rz(psi) p_l + t, i.e. psi is the
  radius-weighted circular mean of each foot's angle about the feet's centroid relative to
  its reference, psi = atan2(sum p~ x r~, sum p~ . r~), and t = mean(r) - Rz(psi) mean(p):
  the body's (x, y). It is exact when the feet sit rigidly on their reference footholds.

Walking (`BodyEstimator(track_footholds=True)`): the seed's rule assumes the feet stay on their
reference footholds, which a walking robot's do not. With tracking on, each leg's reference is
re-set where its foot touches down (its world position under this period's estimate from the
feet that were already down; with fewer than two of those, under the last period's estimate),
and the rigid fit uses the stance feet only: leg odometry, so x, y and yaw follow the body over
the ground instead of snapping back with every step.

Where a foot lands. A swinging foot trails its set-point (the joints' pneumatic lag), so at the
plan's touch-down it is still in the air, short of where it lands (measured on the walk: the
odometry read 0.70 of the distance the body walked). Given each foot's load (`loaded`, its
strain gages: `hlc.posture.foot_loads`), a stance foot's foothold is registered again every
period until its foot is first loaded, and so stays where the forward kinematics put the foot
when it landed; a foot not yet landed adds nothing of its own to the fit (its reference is
where the other feet's estimate puts it), and the footholds are placed from the landed feet.
The plane keeps the plan's stance feet. Without loads a foothold is registered once, at the
plan's touch-down.

With fewer than 3 stance feet the plane is undetermined: roll, pitch and height are then taken
from `previous` (zero for the first call) and `plane_ok` is False.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from hlc.posture import estimate_kernels as kernels
from kinematics.geometry import standing_angle

if TYPE_CHECKING:
    from kinematics.legs import LegKinematics

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class BodyEstimate:
    """Body pose from the feet: x, y (m) and yaw (rad) in the reference foothold frame; height
    (m) above the stance feet's plane; roll, pitch (rad) of the body relative to that plane."""

    x: float
    y: float
    height: float
    roll: float
    pitch: float
    yaw: float
    plane_ok: bool = True

    def as_array(self) -> Array:
        """(x, y, height, roll, pitch, yaw)."""
        return np.array((self.x, self.y, self.height, self.roll, self.pitch, self.yaw))


ZERO_ESTIMATE = BodyEstimate(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)


def heading_rotation(roll: float, pitch: float) -> Array:
    """C_h = Ry(pitch) Rx(roll): body-frame vectors to the heading frame (3 x 3)."""
    result: Array = kernels.heading_rotation(float(roll), float(pitch))
    return result


def standing_angles(kin: LegKinematics) -> list[float]:
    """Config-order joint angles of the default standing pose (`kinematics.geometry`)."""
    q = [0.0] * kin.n_joints
    for leg, kinds, index in zip(kin.legs, kin.kinds, kin.joint_index, strict=True):
        for kind, j in zip(kinds, index, strict=True):
            q[j] = standing_angle(leg, kind)
    return q


def reference_footholds(kin: LegKinematics) -> Array:
    """(legs, 2) default reference footholds: the standing pose's feet, body at the origin."""
    return kin.foot_positions(standing_angles(kin))[:, :2].copy()


def estimate_from_feet(feet: Array, stance: npt.ArrayLike, reference_xy: Array,
                       previous: BodyEstimate = ZERO_ESTIMATE,
                       fit: npt.ArrayLike | None = None) -> tuple[BodyEstimate, Array]:
    """The estimate from (legs, 3) body-frame foot centres and a stance mask, plus the
    (legs, 3) feet in the heading frame (what the force distribution uses). `fit` selects the
    feet of the planar rigid fit (default: all, the seed's rule). One compiled call
    (`estimate_kernels.estimate`)."""
    feet = np.ascontiguousarray(feet, dtype=np.float64)
    mask = np.ascontiguousarray(stance, dtype=np.bool_)
    chosen = np.ones(len(feet), dtype=np.bool_) if fit is None else np.ascontiguousarray(fit, dtype=np.bool_)
    x, y, height, roll, pitch, yaw, plane_ok, level = kernels.estimate(
        feet, mask, np.ascontiguousarray(reference_xy, dtype=np.float64), float(previous.roll),
        float(previous.pitch), float(previous.height), chosen)
    return BodyEstimate(float(x), float(y), float(height), float(roll), float(pitch), float(yaw),
                        bool(plane_ok)), level


YawSource = Callable[[float], float]  # the feet's fitted yaw -> the yaw to use (a gyro's heading)


def under_yaw(est: BodyEstimate, level: Array, reference_xy: Array, fit: npt.NDArray[np.bool_],
              yaw: YawSource) -> BodyEstimate:
    """`est` with its yaw from `yaw` (given the feet's own) and its x, y the least-squares
    translation of the fit's feet under that yaw: t = mean(r) - Rz(psi) mean(p), the rigid fit's
    own formula with psi held instead of fitted (`hlc.posture.heading`: a gyro's heading)."""
    psi = float(yaw(est.yaw))
    c, s = math.cos(psi), math.sin(psi)
    p = level[fit, :2].mean(axis=0)
    r = reference_xy[fit].mean(axis=0)
    return replace(est, x=float(r[0] - (c * p[0] - s * p[1])), y=float(r[1] - (s * p[0] + c * p[1])), yaw=psi)


class BodyEstimator:
    """`estimate_from_feet` fed by forward kinematics, remembering the previous estimate."""

    def __init__(self, kin: LegKinematics, reference_xy: Array | None = None,
                 track_footholds: bool = False) -> None:
        self.kin = kin
        # a copy: foothold tracking writes into it
        self.reference_xy = (reference_footholds(kin) if reference_xy is None
                             else np.array(reference_xy, dtype=np.float64).reshape(len(kin.legs), 2))
        self.previous = ZERO_ESTIMATE
        self.track_footholds = track_footholds
        self._stance: npt.NDArray[np.bool_] | None = None
        # each stance foot loaded since its touch-down (all, without loads: the plan's timing)
        self._landed = np.ones(len(kin.legs), dtype=np.bool_)
        self._all_feet = np.ones(len(kin.legs), dtype=np.bool_)  # the fit's feet by default
        self.feet_yaw = 0.0  # the last fit's own yaw, before a `yaw` source replaced it

    def step(self, joint_angles: npt.ArrayLike, stance: npt.ArrayLike
             ) -> tuple[BodyEstimate, Array, Array, tuple[Array, ...]]:
        """(estimate, body-frame feet (legs, 3), heading-frame feet (legs, 3), each leg's foot
        Jacobian rows from the same FK pass) at config-order joint angles."""
        est, feet, level, jac = self.step_padded(joint_angles, stance)
        jacs = tuple(jac[i, :, : len(slots)] for i, slots in enumerate(self.kin.slots))
        return est, feet, level, jacs

    def step_padded(self, joint_angles: npt.ArrayLike, stance: npt.ArrayLike,
                    yaw: YawSource | None = None, loaded: npt.ArrayLike | None = None,
                    measured: tuple[Array, Array] | None = None) -> tuple[BodyEstimate, Array, Array, Array]:
        """`step` with the Jacobians as the forward kinematics gives them: one (legs, 3,
        max_leg_joints) array, a leg's columns past its joints zero (the posture step's
        distribution takes them so). `yaw`: where the yaw comes from instead of the feet (the
        gyro's heading, `hlc.posture.heading`), for the estimate and for the footholds that
        touch down (so the reference frame is the gyro's, and odometry's x, y follow it).
        `loaded`: each foot's strain-gage verdict (module doc, "Where a foot lands");
        `measured`: this period's feet and Jacobians if the caller already ran the forward
        kinematics on `joint_angles`."""
        feet, jac = self.kin.feet_and_jacobians(joint_angles) if measured is None else measured
        mask = np.ascontiguousarray(stance, dtype=np.bool_)
        fit = None
        if self.track_footholds:
            if self._stance is not None:
                # the feet to register: new to stance, or in stance and not yet landed (module
                # doc, "Where a foot lands"); from the landed feet that were already down
                before = self._landed
                if loaded is not None:
                    self._landed = mask & (self._landed | np.asarray(loaded, dtype=np.bool_))
                landed = mask & (~self._stance | ~before)
                if landed.any():
                    # where those feet are in the world: by this period's estimate from the feet
                    # that were already down (the last period's would be one period behind)
                    held = mask & self._stance & before
                    if held.sum() >= 2:
                        now, held_level = estimate_from_feet(feet, mask, self.reference_xy, self.previous,
                                                             held)
                        if yaw is not None:
                            now = under_yaw(now, held_level, self.reference_xy, held, yaw)
                    else:
                        now = self.previous
                    level = feet[landed] @ heading_rotation(now.roll, now.pitch).T
                    c, s = math.cos(now.yaw), math.sin(now.yaw)
                    self.reference_xy[landed, 0] = c * level[:, 0] - s * level[:, 1] + now.x
                    self.reference_xy[landed, 1] = s * level[:, 0] + c * level[:, 1] + now.y
            self._stance = mask.copy()
            fit = mask
        # `estimate_from_feet` on the arrays at hand, already contiguous and typed (its
        # conversions were a third of its cost)
        prev = self.previous
        x, y, height, roll, pitch, psi, plane_ok, level = kernels.estimate(
            feet, mask, np.ascontiguousarray(self.reference_xy, dtype=np.float64), float(prev.roll),
            float(prev.pitch), float(prev.height), self._all_feet if fit is None else fit)
        est = BodyEstimate(float(x), float(y), float(height), float(roll), float(pitch), float(psi),
                           bool(plane_ok))
        self.feet_yaw = est.yaw
        if yaw is not None:
            est = under_yaw(est, level, self.reference_xy, self._all_feet if fit is None else fit, yaw)
        self.previous = est
        return est, feet, level, jac
