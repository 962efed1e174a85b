"""The LLC's strain gages: counts -> foot force, and positive load feedback in the joint law.

Calibration (`robot.strain`, the robot's, shared with the simulator's gage model
`sim_backend.sensors`): a leg's three gages (IPF, IPT, OPT, `LegConfig.strain_channels`) read

    counts = mid + C f,   C = (mid / full_scale_n) M,   mid = (2^bits - 1) / 2,

f the foot force (N) the ground pushes on the foot, in the leg frame the gages sit in (fixed to
the coxa: x outward along the leg plane's horizontal, y forward out of it, z up the coxa;
`Mechanics.leg_frame_forces`). `StrainCalibration` inverts it once at construction,
f = C^-1 (counts - mid), and keeps C^-1 as nine Python floats per leg, so the tick's conversion
is nine multiplications and six additions on the raw counts: no numpy, nothing allocated but
the floats. One matrix for every leg (the config has one); the per-leg tables leave room for
per-leg calibrations.

Positive load feedback (seed 7.1.4, Figure 40; the filter is `llc.control.filters.LoadFeedback`)
------------------------------------------------------------------------------------------------
The seed treats "an entire leg as the actuator in Figure 40, and the body of the robot as the
mass": the component of the sensed foot force along a preferred direction d is the actuator's
load, fed back positively with gain G_f <= 1. For a leg to push along d with that load, joint
j adds the torque that holds a foot force along d statically, tau = -J^T d (F . d) (a massless
leg in equilibrium under the ground's force F: tau + J^T F = 0). So joint j's feedback is

    tau_j = G_f,j * k_j * (F_lp . d),   k_j = -(J_j . d)   (N m per N; J_j = dp_foot/dq_j)

at G_f = 1 the feedback alone is the joint's share of holding the sensed load: the actuator's
output fed back at unit gain, as in Figure 40 (tau_j = G_f times the joint's static torque).

Defaults (`default_load_feedback`), the same rule for every joint:
  * d = the leg's vertical, (0, 0, 1) in the leg frame (up the coxa): the support load the
    posture controller plans, and the direction the legs carry the body's weight in.
  * k_j = -(dp_z/dq_j) from `kinematics.legs.LegKinematics` at the standing pose
    (`kinematics.geometry.standing_angle`: coxa and tibia vertical; with the body-coxa joints at
    zero the leg frame's z is the body's). Only the CTF (femur) joints move the foot vertically
    there: k = -(the foot's horizontal distance from the CTF axis) = -0.102 m (front), -0.115 m
    (middle), -0.132 m (rear). Negative: a ground reaction up the leg (F . d > 0) asks for
    femur-down torque, which presses the foot into the ground, i.e. the leg pushes the body up
    harder along the load it already carries -- positive feedback, the leg yields less.
  * Every other joint's k is 0 (|k| below 1e-9 m is snapped to 0: the FT with the tibia
    vertical, the body-coxa joints whose axes are vertical or pass over the foot): at the
    nominal pose they do not move the foot along the leg's vertical, so a gain set on them has
    no effect until `LoadFeedback.configure` gives them a direction and lever.
  * G_f = 0 for every joint (off), force low-pass tau 5 ms (`LoadFeedback`'s default), no gain
    slew (the gain steps when set; the filter restarts from the current load when a joint is
    switched on, so a loaded leg sees no ramp from 0 N).

`LegLoadFeedback` is the joint law's hook (`SpringLaw.load_feedback`): called in the position
modes with (joint, raw counts), it returns exactly 0.0 for a joint whose gain is 0 (one list
read: off costs one call), else reads the joint's leg's three counts, converts them and steps
the filter. A force the filter refuses (NaN/inf/huge: cannot come from integer counts) returns
NaN, which the law turns into FAULT_NUMERIC (the joint is disabled, never driven).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from llc.control.filters import LoadFeedback

if TYPE_CHECKING:
    from config.schema import Robot3Config, RobotConfig

__all__ = ["LegLoadFeedback", "StrainCalibration", "default_load_feedback"]

LEG_VERTICAL = (0.0, 0.0, 1.0)  # up the coxa, leg frame
_LEVER_SNAP_M = 1e-9
# a joint's leg: its three strain channels, the zero (mid-scale counts), C^-1 row-major
_Consts = tuple[int, int, int, float, float, float, float, float, float, float, float, float, float]


class StrainCalibration:
    """Counts -> leg-frame foot force (N) with the robot's calibration, per leg."""

    __slots__ = ("channels", "inverse", "legs", "mid")

    def __init__(self, robot: RobotConfig) -> None:
        self.mid = robot.adc.max_count / 2.0
        strain = robot.strain
        c = (self.mid / strain.full_scale_n) * np.array(strain.matrix, dtype=float)  # counts per N
        inv = np.linalg.inv(c)  # the simulator's `Sensors.inverse`, the same computation
        row = tuple(float(v) for v in inv.ravel())
        self.legs = tuple(leg.name for leg in robot.legs)
        self.channels: tuple[tuple[int, int, int], ...] = tuple(leg.strain_channels for leg in robot.legs)
        self.inverse: tuple[tuple[float, ...], ...] = tuple(row for _ in robot.legs)  # 9 per leg

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> StrainCalibration:
        return cls(cfg.robot)

    def force(self, leg: int, raw: Sequence[int]) -> tuple[float, float, float]:
        """Leg `leg`'s foot force (fx, fy, fz) N from the full raw-count list. Not for the tick
        (it builds a tuple); `LegLoadFeedback` inlines the same arithmetic."""
        a, b, c = self.channels[leg]
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = self.inverse[leg]
        mid = self.mid
        u = raw[a] - mid
        v = raw[b] - mid
        w = raw[c] - mid
        return (m00 * u + m01 * v + m02 * w, m10 * u + m11 * v + m12 * w, m20 * u + m21 * v + m22 * w)


def default_load_feedback(robot: RobotConfig) -> list[tuple[tuple[float, float, float], float]]:
    """Per joint (config order): (direction, lever m) -- the leg's vertical and -(dp_z/dq_j) at
    the standing pose (module docstring)."""
    from kinematics.geometry import standing_angle
    from kinematics.legs import LegKinematics

    kin = LegKinematics(robot)
    q = [standing_angle(j.leg, j.name.partition(".")[2]) for j in robot.joints]
    _, jacobians = kin.solve(q)
    out: list[tuple[tuple[float, float, float], float]] = [(LEG_VERTICAL, 0.0)] * len(robot.joints)
    for joints, rows in zip(kin.joint_index, jacobians, strict=True):
        for col, j in enumerate(joints):
            dz = rows[2][col]  # leg-frame z = body z at zero body-coxa angles
            lever = -dz if abs(dz) >= _LEVER_SNAP_M else 0.0
            out[j] = (LEG_VERTICAL, lever)
    return out


class LegLoadFeedback:
    """The spring law's `load_feedback` hook: positive load feedback per joint, off by default."""

    __slots__ = ("_consts", "_on", "calibration", "feedback", "names")

    def __init__(self, robot: RobotConfig, update_hz: float) -> None:
        self.calibration = StrainCalibration(robot)
        self.names = tuple(j.name for j in robot.joints)
        n = len(robot.joints)
        self.feedback = LoadFeedback(update_hz, n)  # every G_f 0
        for j, (direction, lever) in enumerate(default_load_feedback(robot)):
            self.feedback.configure(j, direction, lever)
        leg_index = {name: i for i, name in enumerate(self.calibration.legs)}
        mid = self.calibration.mid
        consts: list[_Consts] = []
        for joint in robot.joints:
            leg = leg_index[joint.leg]
            a, b, c = self.calibration.channels[leg]
            m00, m01, m02, m10, m11, m12, m20, m21, m22 = self.calibration.inverse[leg]
            consts.append((a, b, c, mid, m00, m01, m02, m10, m11, m12, m20, m21, m22))
        self._consts: tuple[_Consts, ...] = tuple(consts)
        self._on = [False] * n  # G_f > 0: read by the tick, written by set_gain

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> LegLoadFeedback:
        return cls(cfg.robot, cfg.llc.pwm_hz)

    # ---- link thread (not real-time) -----------------------------------------------------------
    def set_gain(self, joint: int, gain: float) -> None:
        """G_f of `joint`, 0..1 (ValueError otherwise, NaN too; nothing changes then). Switching
        a joint on restarts its force filter at the next sample (no ramp from 0 N)."""
        fb = self.feedback
        if not 0 <= joint < len(self._on):
            raise ValueError(f"joint {joint} does not exist (0..{len(self._on) - 1})")
        g = float(gain)
        if not 0.0 <= g <= 1.0:
            fb.set_gain(joint, g)  # raises, naming the seed's limit
        if g == 0.0:
            self._on[joint] = False  # first: the tick stops stepping, then the gain goes
            fb.set_gain(joint, 0.0)
            return
        if not self._on[joint]:
            fb.reset(joint)
        fb.set_gain(joint, g)
        self._on[joint] = True

    def gain(self, joint: int) -> float:
        return self.feedback.gain(joint)

    # ---- the tick ---------------------------------------------------------------------------------
    def __call__(self, joint: int, raw: Sequence[int]) -> float:
        """Feedback torque (N m) of `joint` for this period; exactly 0.0 when its G_f is 0, NaN
        if the force cannot be used (the law faults the joint). Real-time."""
        if not self._on[joint]:
            return 0.0
        a, b, c, mid, m00, m01, m02, m10, m11, m12, m20, m21, m22 = self._consts[joint]
        u = raw[a] - mid
        v = raw[b] - mid
        w = raw[c] - mid
        try:
            return self.feedback.step(joint, m00 * u + m01 * v + m02 * w, m10 * u + m11 * v + m12 * w,
                                      m20 * u + m21 * v + m22 * w)
        except ValueError:
            return math.nan
