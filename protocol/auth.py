"""Optional authentication for links that cross a network (off on a wired serial link).

With a shared key configured (`link.auth_key_file`), every frame's payload is followed by

    counter  u64 big-endian   strictly increasing per sender; starts at the sender's wall
                              clock in µs, so a restarted sender is still ahead of every frame
                              it sent before
    tag      8 bytes          HMAC-SHA256(key, direction ‖ header ‖ payload ‖ counter)[:8]

inside the same COBS/CRC frame (the CRC still guards against line noise; the tag against
forgery). `direction` is the sender's role byte, so a frame cannot be reflected back to the
side that sent it. A receiver drops, and counts, every frame whose tag does not match
(`unauthenticated`) and every frame whose counter is not above the last one it accepted
from that peer (`replayed`). 16 bytes per frame: a sensor frame becomes 90 bytes, which is
why this is meant for network links, not for the 115200 bps serial line.

A truncated tag of 64 bits leaves an attacker a 2^-64 chance per forged frame; the counter
makes a recorded frame worthless once a newer one has been accepted.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from collections.abc import Callable
from pathlib import Path

from protocol.catalog import MAX_PAYLOAD, Message
from protocol.codec import Frame, FrameDecoder, decode_message, encode_frame, payload_of
from protocol.errors import DecodeError, ProtocolError

COUNTER_SIZE = 8
TAG_SIZE = 8
AUTH_OVERHEAD = COUNTER_SIZE + TAG_SIZE
MIN_KEY_BYTES = 16


class AuthKeyError(ProtocolError):
    """The key file is missing, unreadable or too short; names the file and why."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


def load_key(path: str | Path) -> bytes:
    """The shared key: the file's bytes, surrounding whitespace removed; at least 16 bytes."""
    name = str(path)
    try:
        key = Path(path).read_bytes().strip()
    except OSError as exc:
        raise AuthKeyError(name, f"cannot read the key file ({exc.strerror})") from None
    if len(key) < MIN_KEY_BYTES:
        raise AuthKeyError(name, f"key has {len(key)} bytes, needs at least {MIN_KEY_BYTES}")
    return key


def _tag(key: bytes, role: int, header: bytes, payload: bytes, counter: bytes) -> bytes:
    mac = hmac.new(key, bytes((role,)), hashlib.sha256)
    mac.update(header)
    mac.update(payload)
    mac.update(counter)
    return mac.digest()[:TAG_SIZE]


class Sealer:
    """The sending side: wire bytes of a message with counter and tag appended."""

    def __init__(self, key: bytes, role: int, clock_us: Callable[[], int] = lambda: time.time_ns() // 1000):
        self.key = key
        self.role = role
        self._counter = clock_us()

    def seal(self, msg: Message, seq: int, credit: int = 0, ack: int = 0) -> bytes:
        payload = payload_of(msg)
        if len(payload) + AUTH_OVERHEAD > MAX_PAYLOAD:
            raise ProtocolError(f"{type(msg).__name__}: {len(payload)} bytes leave no room for the tag")
        self._counter += 1
        counter = self._counter.to_bytes(COUNTER_SIZE, "big")
        frame = Frame(msg.TYPE_ID, seq, credit, ack, payload)
        header = bytes((msg.TYPE_ID, seq, credit << 4 | ack))
        tag = _tag(self.key, self.role, header, payload, counter)
        return encode_frame(frame._replace(payload=payload + counter + tag))


class Opener:
    """The receiving side: a FrameDecoder whose frames must carry a good tag and a fresh
    counter from `peer_role`. Never raises on bad input; counts what it drops."""

    def __init__(self, key: bytes, peer_role: int, repair: bool = False) -> None:
        self.key = key
        self.peer_role = peer_role
        self.decoder = FrameDecoder(repair)
        self.last_counter = -1
        self.unauthenticated = 0
        self.replayed = 0
        self.payload_errors = 0

    def feed_messages(self, data: bytes) -> list[tuple[Frame, Message]]:
        out: list[tuple[Frame, Message]] = []
        for frame in self.decoder.feed(data):
            body = frame.payload
            if len(body) < AUTH_OVERHEAD:
                self.unauthenticated += 1
                continue
            payload = body[:-AUTH_OVERHEAD]
            counter = body[-AUTH_OVERHEAD:-TAG_SIZE]
            header = bytes((frame.type_id, frame.seq, frame.credit << 4 | frame.ack))
            if not hmac.compare_digest(_tag(self.key, self.peer_role, header, payload, counter),
                                       body[-TAG_SIZE:]):
                self.unauthenticated += 1
                continue
            value = int.from_bytes(counter, "big")
            if value <= self.last_counter:
                self.replayed += 1
                continue
            plain = frame._replace(payload=payload)
            try:
                message = decode_message(plain)
            except DecodeError:
                self.payload_errors += 1
                continue
            self.last_counter = value
            out.append((plain, message))
        return out
