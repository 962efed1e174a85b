"""The virtual model (seed section 3.3): springs and dampers from the body to a target pose.

Pratt's "granny walker" (springs between body and ground for height and attitude) and
"dog-track bunny" (a damper to a moving target for propulsion), as the seed adopts them. Six
axes, each a spring on the pose error and a damper on the velocity error, plus the weight as a
feed-forward on F_z:

    F_x = k_fore (x_t - x)' + d_fore (vx_t - vx)'        (' = the heading frame's x component
    F_y = k_lateral (y_t - y)' + d_lateral (vy_t - vy)'        of the world-frame error)
    F_z = weight + k_height (h_t - h) + d_height (0 - dh/dt)
    M_x = k_roll (roll_t - roll) - d_roll droll/dt,   M_y = k_pitch (pitch_t - pitch) - d_pitch dpitch/dt
    M_z = k_yaw wrap(yaw_t - yaw) + d_yaw (yaw_rate_t - dyaw/dt)

F and M act on the body at its origin, in the heading frame (`hlc.posture.estimate`); x, y and
yaw errors are measured in the reference foothold frame and turned by -yaw into the heading
frame. The body's velocities are backward differences of successive estimates (so the first
step has no damping). A moving target is a `Target` with velocities; `Target.advanced(dt)`
moves it (the bunny runs ahead at (vx, vy, yaw_rate); the springs pull, the dampers match
its speed). Gains: `config.schema.PostureConfig` (the `[hlc.posture]` section), a frozen
dataclass that rejects unknown keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from config.schema import PostureConfig
from hlc.posture.estimate import BodyEstimate

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Target:
    """Target body pose (reference foothold frame; height above the stance plane) and the
    target's velocity (world x, y m/s, yaw rad/s)."""

    x: float = 0.0
    y: float = 0.0
    height: float = 0.20
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0

    def advanced(self, dt: float) -> Target:
        """The moving target after `dt` seconds."""
        return replace(self, x=self.x + self.vx * dt, y=self.y + self.vy * dt,
                       yaw=self.yaw + self.yaw_rate * dt)


def wrap(angle: float) -> float:
    """`angle` into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class VirtualModel:
    """F and M on the body from the estimate and the target; remembers the last estimate."""

    def __init__(self, gains: PostureConfig) -> None:
        self.gains = gains
        self._last: BodyEstimate | None = None

    def reset(self) -> None:
        self._last = None

    def step(self, est: BodyEstimate, target: Target, dt: float) -> tuple[Array, Array]:
        """(F (3,), M (3,)) in the heading frame, N and N m."""
        k = self.gains
        last = self._last
        if last is None or dt <= 0.0:
            vx = vy = vz = vr = vp = vyaw = 0.0
        else:
            vx, vy, vz = (est.x - last.x) / dt, (est.y - last.y) / dt, (est.height - last.height) / dt
            vr, vp = (est.roll - last.roll) / dt, (est.pitch - last.pitch) / dt
            vyaw = wrap(est.yaw - last.yaw) / dt
        self._last = est
        # horizontal errors, world frame -> heading frame (by -yaw), then the per-axis gains
        cy, sy = math.cos(est.yaw), math.sin(est.yaw)
        ex, ey = target.x - est.x, target.y - est.y
        evx, evy = target.vx - vx, target.vy - vy
        force = np.array((k.k_fore * (cy * ex + sy * ey) + k.d_fore * (cy * evx + sy * evy),
                          k.k_lateral * (cy * ey - sy * ex) + k.d_lateral * (cy * evy - sy * evx),
                          k.supported_n + k.k_height * (target.height - est.height) - k.d_height * vz))
        moment = np.array((k.k_roll * (target.roll - est.roll) - k.d_roll * vr,
                           k.k_pitch * (target.pitch - est.pitch) - k.d_pitch * vp,
                           k.k_yaw * wrap(target.yaw - est.yaw) + k.d_yaw * (target.yaw_rate - vyaw)))
        return force, moment
