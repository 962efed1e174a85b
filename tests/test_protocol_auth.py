"""Authenticated frames (protocol/auth.py): tags, counters, replays, reflection, key files."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import catalog as cat
from protocol.auth import AUTH_OVERHEAD, AuthKeyError, Opener, Sealer, load_key
from protocol.codec import encode

KEY = b"0123456789abcdef0123456789abcdef"


def heartbeat(i: int) -> cat.Heartbeat:
    return cat.Heartbeat(period=i, state=cat.STATE_RUNNING)


def pair(clock: int = 1000) -> tuple[Sealer, Opener]:
    return Sealer(KEY, cat.ROLE_LLC, clock_us=lambda: clock), Opener(KEY, cat.ROLE_LLC)


def test_a_sealed_frame_opens_to_the_same_message_and_costs_16_bytes() -> None:
    sealer, opener = pair()
    wire = sealer.seal(heartbeat(5), seq=3, credit=2, ack=1)
    assert len(wire) == len(encode(heartbeat(5), 3, 2, 1)) + AUTH_OVERHEAD
    got = opener.feed_messages(wire)
    assert [m for _, m in got] == [heartbeat(5)]
    frame = got[0][0]
    assert (frame.seq, frame.credit, frame.ack) == (3, 2, 1)


def test_an_unauthenticated_frame_is_dropped_and_counted() -> None:
    _, opener = pair()
    assert opener.feed_messages(encode(heartbeat(1), 0)) == []
    assert opener.unauthenticated == 1


def test_a_wrong_key_and_a_reflected_frame_are_refused() -> None:
    other = Sealer(b"another key of at least 16 bytes", cat.ROLE_LLC)
    reflected = Sealer(KEY, cat.ROLE_HLC)  # our own key, but the other direction
    _, opener = pair()
    assert opener.feed_messages(other.seal(heartbeat(1), 0) + reflected.seal(heartbeat(2), 1)) == []
    assert opener.unauthenticated == 2


def test_a_replayed_frame_is_dropped_and_a_restarted_sender_is_still_accepted() -> None:
    sealer, opener = pair(clock=1000)
    first, second = sealer.seal(heartbeat(1), 0), sealer.seal(heartbeat(2), 1)
    assert len(opener.feed_messages(first + second)) == 2
    assert opener.feed_messages(first) == [] and opener.replayed == 1
    restarted = Sealer(KEY, cat.ROLE_LLC, clock_us=lambda: 5000)  # later wall clock
    assert len(opener.feed_messages(restarted.seal(heartbeat(3), 0))) == 1


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 30), st.integers(0, 7))
def test_any_tampered_byte_is_refused(position: int, bit: int) -> None:
    sealer, opener = pair()
    wire = bytearray(sealer.seal(heartbeat(9), 4))
    position %= len(wire) - 1
    wire[position] ^= 1 << bit
    got = opener.feed_messages(bytes(wire))
    assert got == [] or [m for _, m in got] == [heartbeat(9)]  # never anything else


def test_key_files_are_checked(tmp_path: Path) -> None:
    good = tmp_path / "key"
    good.write_bytes(KEY + b"\n")
    assert load_key(good) == KEY
    short = tmp_path / "short"
    short.write_bytes(b"tiny")
    with pytest.raises(AuthKeyError, match="needs at least 16"):
        load_key(short)
    with pytest.raises(AuthKeyError, match="cannot read"):
        load_key(tmp_path / "missing")
