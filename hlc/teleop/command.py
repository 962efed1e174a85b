"""The velocity command teleoperation asks for, and what makes one malformed.

A `TwistCommand` is what a person asks the robot to do, in the body frame: forward and
sideways speed and yaw rate. Whether the gait can do it is not decided here: the HLC's velocity
command limits it (and counts what it clamps). Here we only refuse what no sane source sends —
a value that is not a finite number, or a magnitude far beyond any hexapod of this size — as
the mark of a broken sender or a misread message, never to be followed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

# Beyond these a command is not a fast request but garbage: Robot 3 walks at centimetres a
# second, so a sender asking 10 m/s or 20 rad/s (over 3 turns a second) is broken.
ABSURD_SPEED_M_S = 10.0
ABSURD_YAW_RATE_RAD_S = 20.0

# Where a command came from (logged on /hlc/cmd_vel): the live view's clients, the keyboard, a
# replayed log; "none" before anything arrived.
Source = Literal["live", "keyboard", "replay", "none"]


@dataclass(frozen=True)
class TwistCommand:
    """Body frame (+x forward, +y left, +z up): m/s, m/s, rad/s (positive turns left)."""

    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0


STOP = TwistCommand()


def command_problem(cmd: TwistCommand) -> str | None:
    """Why `cmd` must be refused (naming the value), or None when it may be followed."""
    values = (("vx_m_s", cmd.vx_m_s), ("vy_m_s", cmd.vy_m_s), ("yaw_rate_rad_s", cmd.yaw_rate_rad_s))
    for name, value in values:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            return f"{name} is {value!r}, not a finite number"
    speed = math.hypot(cmd.vx_m_s, cmd.vy_m_s)
    if speed > ABSURD_SPEED_M_S:
        return f"speed {speed:.3g} m/s is beyond {ABSURD_SPEED_M_S:g} m/s: a broken sender"
    if abs(cmd.yaw_rate_rad_s) > ABSURD_YAW_RATE_RAD_S:
        return (f"yaw rate {cmd.yaw_rate_rad_s:.3g} rad/s is beyond {ABSURD_YAW_RATE_RAD_S:g} rad/s: "
                "a broken sender")
    return None
