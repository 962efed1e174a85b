"""Teleoperation's input: velocity commands from the Foxglove app and the keyboard, held for
the HLC loop. The HLC's velocity command (its limiter and the gait that follows it) consumes them.

- `TwistCommand`, `STOP` (command.py): forward, sideways speed and yaw rate, body frame.
- `TeleopInput` (holder.py): sources `offer(cmd, t_s, source)`; the loop reads `current(now_s)`
  (or `reading(now_s)`, with the counters): the newest, or STOP after `hlc.command.timeout_s`.
- `decode_twist` (twist.py): geometry_msgs/Twist in JSON or ROS 2 CDR.
- `cmd_vel_topic` (live.py): `/cmd_vel` for `mcaplog.live.live_server(client_topics=...)`.
- `KeyboardTeleop` (keyboard.py) over `key_to_command`, `parse_keys` (keys.py).
- `cmd_vel_body` (record.py): the `/hlc/cmd_vel` log record.
"""

from hlc.teleop.command import STOP, Source, TwistCommand, command_problem
from hlc.teleop.holder import TeleopInput, TeleopReading
from hlc.teleop.keyboard import KeyboardTeleop
from hlc.teleop.keys import key_to_command, parse_keys
from hlc.teleop.live import CMD_VEL_TOPIC, cmd_vel_topic, offer_twist_message
from hlc.teleop.record import cmd_vel_body
from hlc.teleop.twist import TWIST_SCHEMA_NAMES, TwistDecodeError, decode_twist

__all__ = ["CMD_VEL_TOPIC", "STOP", "TWIST_SCHEMA_NAMES", "KeyboardTeleop", "Source", "TeleopInput",
           "TeleopReading", "TwistCommand", "TwistDecodeError", "cmd_vel_body", "cmd_vel_topic",
           "command_problem", "decode_twist", "key_to_command", "offer_twist_message", "parse_keys"]
