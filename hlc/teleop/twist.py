"""`geometry_msgs/Twist` off the wire, JSON or ROS 2 CDR, as a `VelocityCommand` (hlc.command).

The Foxglove app's Teleop panel publishes Twist in whichever encoding the server offers (we
offer json and cdr); ROS 1 and ROS 2 name the schema `geometry_msgs/Twist` and
`geometry_msgs/msg/Twist`. A Twist carries six numbers; a walking robot follows three of them
(linear.x, linear.y, angular.z), and the others must still be numbers for the message to count
as a Twist. Anything else raises `TwistDecodeError` — and only that, whatever the bytes — so a
caller counts it and carries on.
"""

from __future__ import annotations

import json
import struct
from typing import Any

from hlc.command import VelocityCommand

TWIST_SCHEMA_NAMES = frozenset({"geometry_msgs/msg/Twist", "geometry_msgs/Twist"})
TWIST_ENCODINGS = ("json", "cdr")

# ROS 2 CDR: a 4-byte encapsulation header (0x00, kind, two option bytes), then the body
# aligned from after the header: two Vector3s, six float64s, no padding between them.
_CDR_HEADER_BYTES = 4
_CDR_KINDS = {0x00: ">", 0x01: "<"}  # CDR_BE, CDR_LE (not the parameter-list kinds)
CDR_TWIST_BYTES = _CDR_HEADER_BYTES + 6 * 8
_AXES = ("x", "y", "z")


class TwistDecodeError(ValueError):
    """A message that is not a Twist in the encoding it came in."""


def decode_twist(encoding: str, data: bytes) -> VelocityCommand:
    """The command in one Twist message of `encoding` ("json" or "cdr")."""
    if encoding == "json":
        return decode_twist_json(data)
    if encoding == "cdr":
        return decode_twist_cdr(data)
    raise TwistDecodeError(f"Twist in encoding {encoding!r}: only {', '.join(TWIST_ENCODINGS)}")


def decode_twist_cdr(data: bytes) -> VelocityCommand:
    """Six float64s after the encapsulation header, little- or big-endian as it says. Exactly
    that long: a longer message is another type (a TwistStamped) read under the wrong name."""
    if len(data) != CDR_TWIST_BYTES:
        raise TwistDecodeError(f"CDR Twist is {CDR_TWIST_BYTES} bytes, got {len(data)}")
    order = _CDR_KINDS.get(data[1]) if data[0] == 0 else None
    if order is None:
        raise TwistDecodeError(f"CDR encapsulation {bytes(data[:2]).hex()} is neither CDR_BE (0000) "
                               "nor CDR_LE (0001)")
    lx, ly, _lz, _ax, _ay, az = struct.unpack_from(f"{order}6d", data, _CDR_HEADER_BYTES)
    return VelocityCommand(lx, ly, az)


def decode_twist_json(data: bytes) -> VelocityCommand:
    """`{"linear": {"x", "y", "z"}, "angular": {"x", "y", "z"}}`; a missing vector or axis is 0
    (the panel sends only what it was configured with, on some versions)."""
    try:
        value = json.loads(bytes(data))
    except (ValueError, RecursionError) as exc:  # not UTF-8, not JSON, nested past the stack
        raise TwistDecodeError(f"Twist is not JSON: {type(exc).__name__}: {str(exc)[:80]}") from None
    if not isinstance(value, dict):
        raise TwistDecodeError(f"JSON Twist is an object, got {type(value).__name__}")
    lx, ly, _lz = _vector(value, "linear")
    _ax, _ay, az = _vector(value, "angular")
    return VelocityCommand(lx, ly, az)


def _vector(message: dict[str, Any], name: str) -> tuple[float, float, float]:
    vector = message.get(name, {})
    if not isinstance(vector, dict):
        raise TwistDecodeError(f"JSON Twist: {name} is an object, got {type(vector).__name__}")
    x, y, z = (_number(vector.get(axis, 0.0), f"{name}.{axis}") for axis in _AXES)
    return x, y, z


def _number(value: Any, where: str) -> float:
    # bool is an int to Python, not a number to a Twist
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TwistDecodeError(f"JSON Twist: {where} is a number, got {type(value).__name__}")
    try:
        return float(value)
    except OverflowError:  # an integer too big for a float: no finite speed
        return float("inf")  # refused downstream as not finite, like 1e999
