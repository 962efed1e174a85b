"""TappedReceiver: every frame reported once, raw, with its fate; decoding unchanged."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import catalog as cat
from protocol.codec import encode
from protocol.tap import TappedReceiver, wire_header
from protocol.wire import PlainReceiver

SENSOR = encode(cat.SensorFrame(tick=7, counts=tuple(range(cat.CHANNELS))), 5, 3, 1)
DUTY = encode(cat.DutyCycles(duty=tuple(range(48))), 9, 0, 0)


def tapped(repair: bool = True) -> tuple[TappedReceiver, list[tuple[bytes, str, int, int]]]:
    seen: list[tuple[bytes, str, int, int]] = []
    return TappedReceiver(PlainReceiver(repair), lambda *a: seen.append(a)), seen


def flip(frame: bytes, byte: int, bit: int = 0) -> bytes:
    b = bytearray(frame)
    b[byte] ^= 1 << bit
    return bytes(b)


def test_each_frame_with_its_result_and_header() -> None:
    rx, seen = tapped()
    crc_bad = flip(flip(SENSOR, 20), 30, 3)  # two flipped bits: beyond repair
    got = rx.feed_messages(SENSOR + flip(DUTY, 12) + crc_bad + b"\x01\x02\x00" + DUTY)
    assert [type(m).__name__ for _, m in got] == ["SensorFrame", "DutyCycles", "DutyCycles"]
    assert [(r, t, s) for _, r, t, s in seen] == [
        ("ok", cat.SensorFrame.TYPE_ID, 5), ("repaired", cat.DutyCycles.TYPE_ID, 9),
        ("crc", 0, 0), ("short", 0, 0), ("ok", cat.DutyCycles.TYPE_ID, 9)]
    assert seen[0][0] == SENSOR and seen[2][0] == crc_bad


def test_frames_split_across_reads_are_reported_when_complete() -> None:
    rx, seen = tapped()
    stream = SENSOR + DUTY
    for i in range(0, len(stream), 7):
        rx.feed_messages(stream[i:i + 7])
    assert [r for _, r, _, _ in seen] == ["ok", "ok"] and [raw for raw, *_ in seen] == [SENSOR, DUTY]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40))
def test_tapping_never_changes_what_is_decoded(seed: int, chunk: int) -> None:
    rng = random.Random(seed)
    parts = []
    for _ in range(12):
        frame = rng.choice([SENSOR, DUTY])
        if rng.random() < 0.4:
            frame = flip(frame, rng.randrange(1, len(frame) - 1), rng.randrange(8))
        parts.append(frame)
    stream = b"".join(parts)
    plain = PlainReceiver(True)
    rx, seen = tapped()
    a, b = [], []
    for i in range(0, len(stream), chunk):
        a += plain.feed_messages(stream[i:i + chunk])
        b += rx.feed_messages(stream[i:i + chunk])
    assert [m for _, m in a] == [m for _, m in b]
    assert plain.counters() == rx.counters()
    decoded = sum(1 for _, r, _, _ in seen if r in ("ok", "repaired", "recovered"))
    assert decoded <= len(b)
    # one report per delimited chunk (a flipped bit can make a 0x00 and split a frame in two)
    assert len(seen) == len([c for c in stream.split(b"\x00")[:-1] if c])


def test_wire_header_reads_what_was_encoded() -> None:
    assert wire_header(SENSOR) == (cat.SensorFrame.TYPE_ID, 5)
    assert wire_header(encode(cat.DutyCycles(duty=(0,) * 48), 0, 0, 0)) == (cat.DutyCycles.TYPE_ID, 0)
    assert wire_header(b"\x00") == (0, 0)
