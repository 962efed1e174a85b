"""What makes a teleop command malformed, and where a command came from.

Teleoperation asks for an `hlc.command.VelocityCommand` (vx forward, vy left in m/s, yaw_rate
turning left in rad/s, body frame), the same command a scenario's plan gives the gait. Whether
the gait can do it is not decided here: the velocity command's limiter clamps it (and counts
what it clamps). Here we only refuse what no sane source sends — a value that is not a finite
number, or a magnitude far beyond any hexapod of this size — as the mark of a broken sender or
a misread message, never to be followed.
"""

from __future__ import annotations

import math
from typing import Literal

from hlc.command import VelocityCommand

# Beyond these a command is not a fast request but garbage: Robot 3 walks at centimetres a
# second, so a sender asking 10 m/s or 20 rad/s (over 3 turns a second) is broken.
ABSURD_SPEED_M_S = 10.0
ABSURD_YAW_RATE_RAD_S = 20.0

# Where a command came from (logged on /hlc/cmd_vel): the live view's clients, the keyboard, a
# replayed log; "none" when no command was taken.
Source = Literal["live", "keyboard", "replay", "none"]


def command_problem(cmd: VelocityCommand) -> str | None:
    """Why `cmd` must be refused (naming the value), or None when it may be followed."""
    for name in ("vx", "vy", "yaw_rate"):
        value = getattr(cmd, name)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            return f"{name} is {value!r}, not a finite number"
    speed = math.hypot(cmd.vx, cmd.vy)
    if speed > ABSURD_SPEED_M_S:
        return f"speed {speed:.3g} m/s is beyond {ABSURD_SPEED_M_S:g} m/s: a broken sender"
    if abs(cmd.yaw_rate) > ABSURD_YAW_RATE_RAD_S:
        return f"yaw rate {cmd.yaw_rate:.3g} rad/s is beyond {ABSURD_YAW_RATE_RAD_S:g} rad/s: a broken sender"
    return None
