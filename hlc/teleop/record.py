"""The `/hlc/cmd_vel` record of one period: what the teleop pilot took, what the gait follows.

The teleop scenario (`hlc.posture_scenarios`) returns one each period from its `records`, which
the HLC daemon logs beside `/hlc/state`; `robot3 replay --into hlc` feeds the commands it says
were taken back in at the same periods (`replay.hlc`).
"""

from __future__ import annotations

from typing import Any

from hlc.command import CommandLimiter, VelocityCommand
from hlc.teleop.holder import Arrival, TeleopCounters

CMD_VEL_RECORD = "/hlc/cmd_vel"


def cmd_vel_body(walking: bool, taken: Arrival | None, limiter: CommandLimiter,
                 counters: TeleopCounters) -> dict[str, Any]:
    """The record's JSON body (schema `robot3.HlcCmdVel`, mcaplog.topics): whether the gait runs
    (`walking`: the pilot takes commands), `taken`, the arrival the pilot took this period (None:
    nothing new); the limiter's output and counts; the input's counters."""
    cmd, out = (taken.command if taken is not None else None), limiter.current
    return {
        "walking": walking,
        "taken": taken is not None,
        "seq": taken.seq if taken is not None else -1,
        "source": taken.source if taken is not None else "none",
        "vx": cmd.vx if cmd is not None else 0.0,
        "vy": cmd.vy if cmd is not None else 0.0,
        "yaw_rate": cmd.yaw_rate if cmd is not None else 0.0,
        "output_vx": out.vx, "output_vy": out.vy, "output_yaw_rate": out.yaw_rate,
        "timed_out": limiter.timed_out,
        **limiter.summary(),
        "accepted": counters.accepted, "refused": counters.refused, "bad_messages": counters.bad_messages,
    }


def taken_command(body: dict[str, Any]) -> VelocityCommand | None:
    """The command a record says was taken, or None (the inverse of `cmd_vel_body`'s part)."""
    if not body["taken"]:
        return None
    return VelocityCommand(float(body["vx"]), float(body["vy"]), float(body["yaw_rate"]))
