"""The `/hlc/cmd_vel` record of one period: what teleop asked for and the input's counters.

One line in the HLC's loop logs it:

    recorder.json("/hlc/cmd_vel", time_ns, cmd_vel_body(teleop.reading(now_s), server))
"""

from __future__ import annotations

from typing import Any

from hlc.teleop.holder import TeleopReading
from mcaplog.live import LiveServer


def cmd_vel_body(reading: TeleopReading, server: LiveServer | None = None) -> dict[str, Any]:
    """The record's JSON body (schema `robot3.HlcCmdVel`, mcaplog.topics); `server`: the live
    server accepting client publishing, whose ignored messages it counts (0 without one)."""
    client = server.client_publish if server is not None else None
    cmd = reading.command
    return {
        "vx_m_s": cmd.vx_m_s, "vy_m_s": cmd.vy_m_s, "yaw_rate_rad_s": cmd.yaw_rate_rad_s,
        "source": reading.source,
        "age_s": -1.0 if reading.age_s is None else reading.age_s,
        "timed_out": reading.timed_out,
        "accepted": reading.accepted, "refused": reading.refused, "bad_messages": reading.bad_messages,
        "client_ignored": client.counts().messages_ignored if client is not None else 0,
    }
