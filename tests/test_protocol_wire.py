"""The wire: COBS, frames, golden bytes worked out by hand, and the streaming decoder under fuzz.

The CRC, the COBS encoder and the u12 layout have their own small reference implementations
here, written from the spec (docs/PROTOCOL.md), so no golden vector is made by the code it
checks.
"""

from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import catalog as cat
from protocol import cobs
from protocol.codec import (
    MAX_ENCODED,
    Frame,
    FrameDecoder,
    decode_frame,
    decode_message,
    encode,
    encode_frame,
    wire_size,
)
from protocol.errors import (
    CobsError,
    CrcError,
    EncodeError,
    FieldDecodeError,
    FrameTooLong,
    FrameTooShort,
    PayloadLengthError,
    ProtocolError,
    UnknownMessageType,
    VersionMismatch,
)

# --- references written from the spec --------------------------------------------------------


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """Bitwise CRC-16/CCITT-FALSE: polynomial 0x1021, MSB first, no reflection, no final XOR."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def ref_cobs(data: bytes) -> bytes:
    """COBS one byte at a time, as in Cheshire & Baker's paper."""
    out = bytearray([0])
    code_at, code = 0, 1
    for b in data:
        if b:
            out.append(b)
            code += 1
        if not b or code == 0xFF:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
    out[code_at] = code
    return bytes(out)


def ref_u12(values: list[int]) -> bytes:
    half = len(values) // 2
    return bytes(v & 0xFF for v in values) + bytes(
        (values[k] >> 8) << 4 | values[k + half] >> 8 for k in range(half))


def ref_frame(type_id: int, payload: bytes, seq: int = 0, credit: int = 0, ack: int = 0,
              version: int = cat.PROTOCOL_VERSION, schema: int = cat.SCHEMA_HASH) -> bytes:
    body = bytes([version << 6 | type_id, seq, credit << 4 | ack]) + payload
    crc = crc16_ccitt_false(schema.to_bytes(4, "big"), crc16_ccitt_false(body))
    return ref_cobs(body + crc.to_bytes(2, "big")) + b"\x00"


def test_reference_crc_is_ccitt_false() -> None:
    assert crc16_ccitt_false(b"123456789") == 0x29B1  # the catalogued check value


# --- COBS ------------------------------------------------------------------------------------

RUN = bytes(range(1, 255))  # 01 02 ... FE: 254 non-zero bytes
COBS_VECTORS = [  # Wikipedia's examples (and the paper's rules), by hand
    (b"", b"\x01"),
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (RUN, b"\xff" + RUN),
    (b"\x00" + RUN, b"\x01\xff" + RUN),
    (RUN + b"\xff", b"\xff" + RUN + b"\x02\xff"),
    (RUN[1:] + b"\xff\x00", b"\xff" + RUN[1:] + b"\xff\x01\x01"),
    (RUN[2:] + b"\xff\x00\x01", b"\xfe" + RUN[2:] + b"\xff\x02\x01"),
]


@pytest.mark.parametrize(("data", "encoded"), COBS_VECTORS)
def test_cobs_golden_vectors(data: bytes, encoded: bytes) -> None:
    assert cobs.encode(data) == encoded
    assert cobs.decode(encoded) == data


def test_cobs_accepts_the_papers_closing_block_after_a_full_run() -> None:
    assert cobs.decode(b"\xff" + RUN + b"\x01") == RUN


@pytest.mark.parametrize(("encoded", "offset"), [(b"", 0), (b"\x05\x11\x22", 0), (b"\x02\x11\x04\x22", 2),
                                                 (b"\x03\x11\x00", 2)])
def test_cobs_refuses_frames_whose_codes_do_not_add_up(encoded: bytes, offset: int) -> None:
    with pytest.raises(CobsError) as e:
        cobs.decode(encoded)
    assert e.value.offset == offset
    assert cobs.decode_aligned(encoded) is None or 0 in encoded


@given(st.binary(max_size=700))
def test_cobs_round_trip_and_no_zero(data: bytes) -> None:
    encoded = cobs.encode(data)
    assert 0 not in encoded
    assert len(encoded) <= cobs.max_encoded_size(len(data))
    assert cobs.decode(encoded) == data
    aligned = cobs.decode_aligned(encoded)
    assert aligned is not None and aligned[1:] == data
    if len(data) < 254:
        assert encoded == ref_cobs(data) and len(aligned) == len(encoded)


@given(st.binary(min_size=1, max_size=300).map(lambda b: b.replace(b"\x00", b"\x07")))
def test_fast_cobs_decoder_agrees_with_the_general_one(encoded: bytes) -> None:
    try:
        expected: bytes | None = cobs.decode(encoded)
    except CobsError:
        expected = None
    aligned = cobs.decode_aligned(encoded)
    assert (aligned[1:] if aligned is not None else None) == expected


# --- golden frames ----------------------------------------------------------------------------

def test_golden_heartbeat() -> None:
    # header: version 3, type 2 -> 0b11_000010 = 0xc2; seq 5; credit 3, ack 9 -> 0x39
    payload = bytes.fromhex("01020304") + b"\x02"  # period 0x01020304, state 2 (running)
    expected = ref_frame(2, payload, seq=5, credit=3, ack=9)
    msg = cat.Heartbeat(period=0x01020304, state=cat.STATE_RUNNING)
    assert encode(msg, seq=5, credit=3, ack=9) == expected
    assert expected[1:4] == b"\xc2\x05\x39"  # no zero in the header: COBS leaves it in place
    frame = decode_frame(expected)
    assert frame == Frame(type_id=2, seq=5, credit=3, ack=9, payload=payload)
    assert decode_message(frame) == msg


def test_golden_txn_result_with_zeros_everywhere() -> None:
    # body e0 00 00 00 00 + CRC (version 3, type 32): the COBS codes point from zero to zero
    body = b"\xe0\x00\x00\x00\x00"
    crc = crc16_ccitt_false(cat.SCHEMA_HASH.to_bytes(4, "big"), crc16_ccitt_false(body))
    c1, c2 = crc >> 8, crc & 0xFF
    assert c1 and c2  # (true for this catalog's hash: the hand-stuffed bytes below rely on it)
    # blocks [e0] [] [] [] [c1 c2]: each code is the block length + 1
    expected = bytes([0x02, 0xE0, 0x01, 0x01, 0x01, 0x03, c1, c2, 0x00])
    assert encode(cat.TxnResult(txn=0, status=cat.STATUS_OK), seq=0) == expected


def test_golden_sensor_frame() -> None:
    counts = [(0x123 * (i + 1)) & 0xFFF for i in range(cat.CHANNELS)]
    payload = bytes.fromhex("0a0b0c0d") + ref_u12(counts)
    assert len(payload) == 4 + 66  # 44 channels (protocol 3: Robot 3's 42 and two spare)
    wire = encode(cat.SensorFrame(tick=0x0A0B0C0D, counts=tuple(counts)), seq=200, credit=8, ack=1)
    assert wire == ref_frame(8, payload, seq=200, credit=8, ack=1)
    assert len(wire) == 77


def test_golden_u12_layout_by_hand() -> None:
    values = [0x123, 0x456, 0x789, 0xABC] + [0] * 20
    payload = decode_frame(encode(cat.JointSetpoints(position=tuple(values)), 0)).payload
    assert payload[:4] == bytes.fromhex("23 56 89 bc") and payload[24:26] == bytes.fromhex("10 40")


def test_golden_foot_forces() -> None:
    forces = [1.0, -2.0, 0.5, 65504.0, -0.0, 2.0 ** -24] + [0.0] * 12
    halves = "3c00 c000 3800 7bff 8000 0001" + " 0000" * 12  # IEEE binary16, by hand
    wire = encode(cat.FootForces(force=tuple(forces)), seq=1)
    assert wire == ref_frame(16, bytes.fromhex(halves), seq=1)
    assert len(wire) == 43


def test_golden_downlink_sensor_reference() -> None:
    # a downlink frame's third header byte is the sensor reference (protocol/freshness.py):
    # reference 0xA7 travels as the nibbles the uplink calls credit (0xA) and ack (0x7)
    values = tuple(range(0, 4096, 171))[:24]
    wire = encode(cat.JointSetpoints(position=values), seq=3, credit=0xA, ack=0x7)
    assert wire == ref_frame(17, ref_u12(list(values)), seq=3, credit=0xA, ack=0x7)
    frame = decode_frame(wire)
    assert (frame.seq, frame.credit << 4 | frame.ack) == (3, 0xA7)


def test_golden_duty_cycles_and_text() -> None:
    duty = tuple(range(0, 96, 2))
    assert encode(cat.DutyCycles(duty=duty), 7) == ref_frame(18, bytes(duty), seq=7)
    text = cat.Text(severity=cat.SEVERITY_WARNING, text="hé")
    assert encode(text, 9) == ref_frame(3, b"\x02h\xc3\xa9", seq=9)


# --- sizes ------------------------------------------------------------------------------------

def test_wire_sizes_reach_the_issue_figures() -> None:
    sensor = cat.SensorFrame(tick=0, counts=(0,) * cat.CHANNELS)
    forces = cat.FootForces(force=(0.0,) * (3 * cat.FEET))
    setpoints = cat.JointSetpoints(position=(0,) * cat.JOINTS)
    assert wire_size(sensor) == len(encode(sensor, 0)) == 77 <= 80
    assert wire_size(forces) == len(encode(forces, 0)) == 43 <= 45
    assert wire_size(setpoints) == len(encode(setpoints, 0)) == 43
    per_period = 115200 / 10 / 80  # bytes one direction carries in a 12.5 ms period
    assert per_period == 144
    assert wire_size(forces) + wire_size(setpoints) <= 0.6 * per_period
    assert wire_size(sensor) <= 0.6 * per_period
    text = cat.Text(severity=0, text="x" * 10)
    assert wire_size(text) == len(encode(text, 0)) == 1 + 10 + 7


# --- header and half floats ---------------------------------------------------------------------

@pytest.mark.parametrize(("seq", "credit", "ack", "field"), [
    (256, 0, 0, "seq"), (-1, 0, 0, "seq"), (1.0, 0, 0, "seq"), (0, 16, 0, "credit"), (0, 0, 16, "ack"),
    (0, 0, -1, "ack"),
])
def test_header_values_out_of_range_are_encode_errors(seq: int, credit: int, ack: int, field: str) -> None:
    with pytest.raises(EncodeError) as e:
        encode(cat.Heartbeat(period=0, state=0), seq, credit, ack)
    assert e.value.field == field and e.value.message_name == "HEARTBEAT"


def test_not_a_catalog_message_is_an_encode_error() -> None:
    with pytest.raises(EncodeError):
        encode(object(), 0)


@given(st.floats(min_value=-65504.0, max_value=65504.0))
def test_halves_round_to_the_nearest(x: float) -> None:
    got = decode_message(decode_frame(encode(cat.FootForces(force=(x,) * 18), 0)))
    assert isinstance(got, cat.FootForces)
    assert got.force[0] == float(np.float16(x))  # numpy's rounding as the independent reference


@given(st.floats(width=16, allow_nan=False, allow_infinity=False))
def test_exact_halves_round_trip(x: float) -> None:
    msg = cat.Gains(txn=1, joint=cat.JOINT_ALL, stiffness=1.0, damping=0.0, feedforward=x)
    assert decode_message(decode_frame(encode(msg, 0))) == msg


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 65504.5, 65520.0, -1e6])
def test_halves_out_of_range_are_encode_errors(bad: float) -> None:
    with pytest.raises(EncodeError) as e:
        encode(cat.FootForces(force=(1.0,) * 17 + (bad,)), 0)
    assert (e.value.message_name, e.value.field) == ("FOOT_FORCES", "force")
    assert "[17]" in e.value.reason
    with pytest.raises(EncodeError) as e:
        encode(cat.Gains(txn=0, joint=0, stiffness=0.0, damping=0.0, feedforward=bad), 0)
    assert e.value.field == "feedforward" and e.value.value is bad


def test_nonfinite_halves_on_the_wire_are_decode_errors() -> None:
    frame = Frame(16, 0, 0, 0, bytes.fromhex("7c00") + bytes(34))  # +inf
    with pytest.raises(FieldDecodeError) as e:
        decode_message(frame)
    assert e.value.field == "force"


# --- strict decoding ------------------------------------------------------------------------------

def test_decode_frame_names_what_is_wrong() -> None:
    with pytest.raises(CrcError) as crc:
        decode_frame(ref_frame(2, bytes(5), schema=cat.SCHEMA_HASH ^ 1))  # another catalog's frame
    assert crc.value.expected != crc.value.actual
    with pytest.raises(FrameTooShort):
        decode_frame(b"\x03\x11\x22\x00")
    with pytest.raises(FrameTooLong) as long:
        decode_frame(b"\x01" * 300)
    assert long.value.actual == 300 and long.value.limit == MAX_ENCODED
    with pytest.raises(CobsError):
        decode_frame(b"\x09\x11\x22\x33\x44\x55\x66")
    with pytest.raises(VersionMismatch) as version:
        decode_frame(ref_frame(2, bytes(5), version=1))  # a build from before the sensor reference
    assert (version.value.expected, version.value.actual) == (3, 1)
    with pytest.raises(UnknownMessageType) as unknown:
        decode_message(decode_frame(ref_frame(63, b"")))
    assert unknown.value.type_id == 63
    with pytest.raises(PayloadLengthError) as length:
        decode_message(Frame(8, 0, 0, 0, bytes(69)))
    assert (length.value.message_name, length.value.expected, length.value.actual) == ("SENSOR_FRAME", 70, 69)


def test_encode_frame_writes_any_type_id() -> None:
    assert encode_frame(Frame(63, 1, 2, 3, b"ab")) == ref_frame(63, b"ab", seq=1, credit=2, ack=3)
    with pytest.raises(EncodeError):
        encode_frame(Frame(64, 0, 0, 0, b""))
    with pytest.raises(EncodeError):
        encode_frame(Frame(1, 0, 0, 0, bytes(201)))


# --- the streaming decoder ----------------------------------------------------------------------

def sensor(i: int) -> bytes:
    counts = tuple((i * 97 + c * 31) % 4096 for c in range(cat.CHANNELS))
    return encode(cat.SensorFrame(tick=i, counts=counts), i & 0xFF)


def feed_in_pieces(decoder: FrameDecoder, data: bytes, cuts: list[int]) -> list[Frame]:
    out: list[Frame] = []
    start = 0
    for cut in [*sorted(c % (len(data) + 1) for c in cuts), len(data)]:
        out += decoder.feed(data[start:cut])
        assert decoder.pending <= MAX_ENCODED
        start = max(start, cut)
    return out


@given(st.binary(max_size=3000), st.lists(st.integers(0, 3000), max_size=12))
def test_random_bytes_never_raise_and_memory_stays_bounded(data: bytes, cuts: list[int]) -> None:
    decoder = FrameDecoder()
    feed_in_pieces(decoder, data, cuts)
    decoder.feed_messages(data)
    assert all(v >= 0 for v in decoder.counters().values())


@given(st.binary(max_size=600), st.integers(0, 5), st.lists(st.integers(0, 2000), max_size=6))
def test_a_good_frame_after_any_garbage_is_recovered(garbage: bytes, k: int, cuts: list[int]) -> None:
    frames = [sensor(i) for i in range(k + 1)]
    got = feed_in_pieces(FrameDecoder(), garbage + b"".join(frames), cuts)
    # even the first, which the garbage runs into when it does not end in 0x00
    assert got[-len(frames):] == [decode_frame(f) for f in frames]


CORRUPTIONS = ("flip", "truncate", "insert", "delete", "zero")


@settings(max_examples=300)
@given(st.integers(2, 6), st.sampled_from(CORRUPTIONS), st.integers(0, 10_000), st.integers(0, 7),
       st.binary(min_size=1, max_size=250), st.lists(st.integers(0, 800), max_size=5))
def test_one_corruption_costs_at_most_the_frame_it_hits(k: int, kind: str, where: int, bit: int,
                                                        junk: bytes, cuts: list[int]) -> None:
    frames = [sensor(i) for i in range(k)] + [encode(cat.Heartbeat(period=k, state=2), k)]
    starts = [sum(len(f) for f in frames[:i]) for i in range(len(frames))]
    stream = bytearray(b"".join(frames))
    pos = where % len(stream)
    hit = max(i for i, s in enumerate(starts) if s <= pos)
    if kind == "flip":
        stream[pos] ^= 1 << bit
    elif kind == "truncate":  # the frame loses its tail, delimiter included
        end = starts[hit] + len(frames[hit])
        del stream[pos:end]
    elif kind == "insert":
        stream[pos:pos] = junk
    elif kind == "delete":
        del stream[pos]
    else:
        stream[pos] = 0
    decoder = FrameDecoder()
    stream += b"\x00"  # an idle delimiter after the last frame, so that nothing stays pending
    got = [m for fr in feed_in_pieces(decoder, bytes(stream), cuts) for m in [decode_message(fr)]]
    originals = [decode_message(decode_frame(f)) for f in frames]
    expected = [m for i, m in enumerate(originals) if i != hit]
    it = iter(got)
    assert all(any(g == m for g in it) for m in expected), (kind, pos, hit)  # in order, none lost
    vanished = kind == "truncate" and pos == starts[hit]  # the whole frame cut out: nothing to see
    if originals[hit] not in got and not vanished:
        good = ("frames_good", "frames_recovered")
        bad = sum(v for name, v in decoder.counters().items() if name not in good)
        assert bad > 0  # what was lost was counted


def test_seeded_long_fuzz_run_loses_only_touched_frames() -> None:
    rng = random.Random(3)
    decoder = FrameDecoder()
    chunks, touched, sent = [], 0, 1500
    for i in range(sent):
        frame = bytearray(sensor(i))
        r = rng.random()
        if r < 0.05:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            touched += 1
        elif r < 0.07:
            frame = frame[: rng.randrange(len(frame))]
            touched += 1
        chunks.append(bytes(frame))
        if rng.random() < 0.03:
            chunks.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400))))
    stream = b"".join(chunks)
    got = 0
    for start in range(0, len(stream), 997):
        got += len(decoder.feed_messages(stream[start:start + 997]))
    assert got >= sent - touched
    assert decoder.crc_failures + decoder.cobs_errors + decoder.too_short + decoder.too_long >= touched // 2


def test_frames_with_a_valid_crc_that_are_not_ours_are_counted() -> None:
    good = sensor(1)
    stream = (ref_frame(63, b"x") + ref_frame(2, bytes(5), version=1)
              + ref_frame(2, bytes(5), schema=0x12345678) + good)
    decoder = FrameDecoder()
    assert decoder.feed(stream) == [decode_frame(good)]
    assert (decoder.unknown_types, decoder.version_mismatches, decoder.crc_failures) == (1, 1, 1)
    assert decoder.frames_good == 1


def test_an_overlong_run_is_counted_once_and_the_next_frame_kept() -> None:
    decoder = FrameDecoder()
    got: list[Frame] = []
    stream = bytes(random.Random(1).randrange(1, 256) for _ in range(10_000)) + sensor(5) + sensor(6)
    for start in range(0, len(stream), 100):
        got += decoder.feed(stream[start:start + 100])
        assert decoder.pending <= MAX_ENCODED
    assert got == [decode_frame(sensor(5)), decode_frame(sensor(6))]
    assert decoder.too_long == 1 and decoder.bytes_discarded == 10_000


def test_every_byte_is_accounted_for() -> None:
    decoder = FrameDecoder()
    stream = b"".join(sensor(i) + (b"\x11\x22\x33" if i % 3 == 0 else b"") for i in range(30)) + b"\x05\x06"
    frames = decoder.feed(stream[:500]) + decoder.feed(stream[500:])
    assert len(frames) == 30  # each bit of garbage runs into the next frame, which is recovered
    assert len(stream) == sum(len(sensor(i)) for i in range(30)) + decoder.bytes_discarded + decoder.pending
    assert decoder.frames_recovered == 10 and decoder.pending == 2


def test_payload_errors_are_counted_by_feed_messages() -> None:
    bad_length = ref_frame(8, bytes(10))
    bad_duty = ref_frame(18, bytes([101]) + bytes(47))
    good = encode(cat.DutyCycles(duty=(5,) * 48), 1)
    decoder = FrameDecoder()
    assert len(decoder.feed(bad_length + bad_duty + good)) == 3  # framing alone does not look inside
    decoder = FrameDecoder()
    got = decoder.feed_messages(bad_length + bad_duty + good)
    assert [m for _, m in got] == [cat.DutyCycles(duty=(5,) * 48)]
    assert decoder.payload_errors == 2 and decoder.frames_good == 1
    assert decoder.bytes_discarded == len(bad_length) + len(bad_duty)


def test_bytearray_input_gives_bytes_payloads() -> None:
    frames = FrameDecoder().feed(bytearray(sensor(3)))
    assert frames == [decode_frame(sensor(3))] and type(frames[0].payload) is bytes


def test_errors_are_one_tree() -> None:
    for exc in (CobsError, CrcError, EncodeError, FieldDecodeError, FrameTooLong, FrameTooShort,
                PayloadLengthError, UnknownMessageType, VersionMismatch):
        assert issubclass(exc, ProtocolError)

