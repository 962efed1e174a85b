"""The Foxglove app's Teleop panel to `TeleopInput`: the `/cmd_vel` topic the live server
accepts client publishing on (mcaplog.live), its messages decoded and offered as they arrive.

    teleop = TeleopInput()
    server = live_server(port, client_topics=[cmd_vel_topic(teleop)])   # before any LiveSink

The handler runs on the SDK's thread: it decodes, reads the clock and offers; a message that
does not decode is counted on the holder (`bad_messages`), never raised.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from hlc.teleop.holder import TeleopInput
from hlc.teleop.twist import TWIST_ENCODINGS, TWIST_SCHEMA_NAMES, TwistDecodeError, decode_twist
from mcaplog.live import ClientMessage, ClientTopic

CMD_VEL_TOPIC = "/cmd_vel"  # pinned by the contract (CONTRACTS.md, Teleop)


def offer_twist_message(teleop: TeleopInput, encoding: str, data: bytes, t_s: float) -> bool:
    """Decode one Twist message and offer it as arrived at `t_s` from the live view; False
    when it did not decode (counted in `bad_messages`) or was refused (`refused`)."""
    try:
        cmd = decode_twist(encoding, data)
    except TwistDecodeError as exc:
        teleop.bad_message(f"live: {exc}")
        return False
    return teleop.offer(cmd, t_s, "live")


def cmd_vel_topic(teleop: TeleopInput, clock: Callable[[], float] = time.monotonic) -> ClientTopic:
    """The `/cmd_vel` client topic, each message offered to `teleop` at `clock()` (the HLC's
    clock: monotonic seconds unless a test gives another)."""

    def handle(message: ClientMessage) -> None:
        offer_twist_message(teleop, message.encoding, message.data, clock())

    return ClientTopic(CMD_VEL_TOPIC, TWIST_SCHEMA_NAMES, TWIST_ENCODINGS, handle)
