"""Teleoperation: velocity commands (`hlc.command.VelocityCommand`) from the Foxglove app and
the keyboard, held for the HLC loop and taken by the gait's pilot; the velocity command's limiter
(its limits, its one timeout, `hlc.command.timeout_s`) does the rest, as for every source.

- `command_problem`, `Source` (command.py): what is refused as malformed; where a command came from.
- `TeleopInput` (holder.py): sources `offer(cmd, t_s, source)`; `latest()` is the newest
  `Arrival` (command, arrival time, source, sequence number); `counters()`.
- `TeleopPilot` (pilot.py): the `teleop` scenario's pilot, each new arrival once, at the period
  it is taken.
- `decode_twist` (twist.py): geometry_msgs/Twist in JSON or ROS 2 CDR.
- `cmd_vel_topic` (live.py): `/cmd_vel` for `mcaplog.live.live_server(client_topics=...)`.
- `KeyboardTeleop` (keyboard.py) over `key_to_command`, `parse_keys` (keys.py).
- `cmd_vel_body` (record.py): the `/hlc/cmd_vel` log record.
"""

from hlc.teleop.command import Source, command_problem
from hlc.teleop.holder import Arrival, TeleopCounters, TeleopInput
from hlc.teleop.keyboard import KeyboardTeleop
from hlc.teleop.keys import key_to_command, parse_keys
from hlc.teleop.live import CMD_VEL_TOPIC, cmd_vel_topic, offer_twist_message
from hlc.teleop.pilot import TeleopPilot
from hlc.teleop.record import CMD_VEL_RECORD, cmd_vel_body, taken_command
from hlc.teleop.twist import TWIST_SCHEMA_NAMES, TwistDecodeError, decode_twist

__all__ = ["CMD_VEL_RECORD", "CMD_VEL_TOPIC", "TWIST_SCHEMA_NAMES", "Arrival", "KeyboardTeleop", "Source",
           "TeleopCounters", "TeleopInput", "TeleopPilot", "TwistDecodeError", "cmd_vel_body",
           "cmd_vel_topic", "command_problem", "decode_twist", "key_to_command", "offer_twist_message",
           "parse_keys", "taken_command"]
