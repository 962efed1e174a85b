"""geometry_msgs/Twist decoding (hlc/teleop/twist.py): CDR against an independent encoder
(mcap-ros2-support's, from the ROS 2 message definition) and struct, both byte orders; JSON as
Foxglove sends it; and whatever the bytes, only TwistDecodeError, counted by the live handler."""

from __future__ import annotations

import contextlib
import json
import struct
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hlc.command import STOP, VelocityCommand
from hlc.teleop import TeleopInput, TwistDecodeError, decode_twist, offer_twist_message
from hlc.teleop.twist import CDR_TWIST_BYTES, decode_twist_cdr, decode_twist_json

# The ROS 2 definition as ROS 2 tools concatenate it (what an MCAP's ros2msg schema holds)
TWIST_MSG = """geometry_msgs/Vector3 linear
geometry_msgs/Vector3 angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""
floats = st.floats(allow_nan=False, allow_infinity=False, width=64)
six = st.tuples(floats, floats, floats, floats, floats, floats)


def _mcap_ros2_encode(values: tuple[float, ...]) -> bytes:
    from mcap_ros2._dynamic import serialize_dynamic

    encode = serialize_dynamic("geometry_msgs/msg/Twist", TWIST_MSG)["geometry_msgs/msg/Twist"]
    lx, ly, lz, ax, ay, az = values
    return bytes(encode({"linear": {"x": lx, "y": ly, "z": lz}, "angular": {"x": ax, "y": ay, "z": az}}))


def _struct_encode(values: tuple[float, ...], big_endian: bool) -> bytes:
    header = b"\x00\x00\x00\x00" if big_endian else b"\x00\x01\x00\x00"
    return header + struct.pack(">6d" if big_endian else "<6d", *values)


def _expected(values: tuple[float, ...]) -> VelocityCommand:
    return VelocityCommand(values[0], values[1], values[5])


@given(six)
def test_cdr_from_an_independent_encoder(values: tuple[float, ...]) -> None:
    data = _mcap_ros2_encode(values)
    assert len(data) == CDR_TWIST_BYTES
    assert data == _struct_encode(values, big_endian=False)  # the layout our struct test assumes
    assert decode_twist("cdr", data) == _expected(values)


@given(six)
def test_cdr_big_endian(values: tuple[float, ...]) -> None:
    assert decode_twist_cdr(_struct_encode(values, big_endian=True)) == _expected(values)


@given(six)
def test_our_cdr_reading_is_the_independent_decoders(values: tuple[float, ...]) -> None:
    from mcap_ros2._dynamic import generate_dynamic

    data = _struct_encode(values, big_endian=True)
    msg = generate_dynamic("geometry_msgs/msg/Twist", TWIST_MSG)["geometry_msgs/msg/Twist"](data)
    assert decode_twist_cdr(data) == VelocityCommand(msg.linear.x, msg.linear.y, msg.angular.z)


@pytest.mark.parametrize(("data", "problem"), [
    (b"\x00\x01\x00\x00" + bytes(47), "52 bytes, got 51"),
    (b"\x00\x01\x00\x00" + bytes(56), "52 bytes, got 60"),  # a TwistStamped's length, say
    (b"\x00\x03\x00\x00" + bytes(48), "neither CDR_BE"),  # parameter list: not a plain Twist
    (b"\x01\x01\x00\x00" + bytes(48), "neither CDR_BE"),
    (b"", "got 0"),
])
def test_cdr_that_is_not_a_twist(data: bytes, problem: str) -> None:
    with pytest.raises(TwistDecodeError, match=problem):
        decode_twist("cdr", data)


def _json(lx: float = 0.0, ly: float = 0.0, az: float = 0.0) -> bytes:
    # what the Foxglove Teleop panel publishes: every field, unused ones 0
    return json.dumps({"linear": {"x": lx, "y": ly, "z": 0}, "angular": {"x": 0, "y": 0, "z": az}}).encode()


@given(floats, floats, floats)
def test_json_round_trip(lx: float, ly: float, az: float) -> None:
    assert decode_twist("json", _json(lx, ly, az)) == VelocityCommand(lx, ly, az)


@pytest.mark.parametrize(("text", "cmd"), [
    ('{"linear": {"x": 0.05}}', VelocityCommand(0.05, 0.0, 0.0)),  # missing fields are 0
    ('{"angular": {"z": -1}}', VelocityCommand(0.0, 0.0, -1.0)),
    ("{}", STOP),
    ('{"linear": {"x": 1, "y": 2, "z": 3}, "angular": {"x": 4, "y": 5, "z": 6}, "extra": 1}',
     VelocityCommand(1.0, 2.0, 6.0)),
])
def test_json_twists(text: str, cmd: VelocityCommand) -> None:
    assert decode_twist_json(text.encode()) == cmd


@pytest.mark.parametrize(("text", "problem"), [
    ("", "not JSON"),
    ("[1, 2]", "is an object, got list"),
    ('{"linear": [0.1, 0, 0]}', "linear is an object"),
    ('{"linear": {"x": "0.1"}}', "linear.x is a number, got str"),
    ('{"angular": {"z": true}}', "angular.z is a number, got bool"),
    ('{"angular": {"x": null}}', "angular.x is a number, got NoneType"),  # unused, still a Twist's
    ("[" * 100_000, "not JSON"),  # nested past the stack
    ("\xff", "not JSON"),
])
def test_json_that_is_not_a_twist(text: str, problem: str) -> None:
    with pytest.raises(TwistDecodeError, match=problem):
        decode_twist("json", text.encode("latin-1"))


def test_json_non_finite_numbers_decode_and_are_refused_by_the_holder() -> None:
    # Python's json reads NaN, Infinity and 1e999; a huge integer has no float: all infinite
    teleop = TeleopInput()
    for text in ('{"linear": {"x": NaN}}', '{"linear": {"y": Infinity}}', '{"angular": {"z": -1e999}}',
                 '{"linear": {"x": ' + "9" * 400 + "}}"):
        assert offer_twist_message(teleop, "json", text.encode(), 1.0) is False
    counts = teleop.counters()
    assert (counts.accepted, counts.refused, counts.bad_messages) == (0, 4, 0) and teleop.latest() is None


def test_an_unknown_encoding_is_not_a_twist() -> None:
    with pytest.raises(TwistDecodeError, match="'ros1'"):
        decode_twist("ros1", b"")


@given(st.sampled_from(["json", "cdr", "protobuf"]), st.binary(max_size=80))
def test_any_bytes_raise_only_decode_errors_and_the_handler_counts_them(encoding: str, data: bytes) -> None:
    try:
        cmd: Any = decode_twist(encoding, data)
    except TwistDecodeError:
        cmd = None
    teleop = TeleopInput()
    taken = offer_twist_message(teleop, encoding, data, 0.0)  # never raises
    counts, latest = teleop.counters(), teleop.latest()
    assert counts.accepted + counts.refused + counts.bad_messages == 1
    assert (cmd is None) == (counts.bad_messages == 1)
    assert taken == (latest is not None)
    if latest is not None:
        assert latest.command == cmd and cmd.finite()


@given(st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
                        st.sampled_from(["linear", "angular", "x", "y", "z", "w"]), inner, max_size=4),
                    max_leaves=12))
def test_any_json_value_raises_only_decode_errors(value: Any) -> None:
    with contextlib.suppress(TwistDecodeError):  # anything else fails the test
        decode_twist("json", json.dumps(value).encode())


@given(six.map(lambda v: _struct_encode(v, big_endian=False)), st.integers(0, CDR_TWIST_BYTES - 1),
       st.integers(0, 255))
def test_cdr_with_a_byte_changed_is_refused_exactly_when_its_header_is_wrong(data: bytes, at: int,
                                                                             byte: int) -> None:
    changed = data[:at] + bytes([byte]) + data[at + 1:]
    header_wrong = (at == 0 and byte != 0) or (at == 1 and byte not in (0, 1))
    try:
        cmd: VelocityCommand | None = decode_twist("cdr", changed)
    except TwistDecodeError:
        cmd = None
    assert (cmd is None) == header_wrong  # the options bytes and every body byte still decode
