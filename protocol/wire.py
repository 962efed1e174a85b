"""What a shell uses to put frames on the wire and take them off: plain or authenticated.

`link_codec(cfg.link, role)` reads `link.auth_key_file`: empty gives the plain codec (COBS +
CRC, `protocol.codec`), a key file gives the authenticated one (`protocol.auth`: every frame
tagged and counted, unauthenticated and replayed frames dropped). Both offer `encode(msg,
seq, credit, ack)` and a receiver with `feed_messages(data)` and the decoder's counters, so
the daemons and the lockstep simulator do not care which is in use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from config.schema import LinkConfig
from protocol import catalog as cat
from protocol.auth import Opener, Sealer, load_key
from protocol.codec import Frame, FrameDecoder, encode


class Receiver(Protocol):
    decoder: FrameDecoder  # the byte-level counters (crc_failures, bytes_discarded, ...)

    def feed_messages(self, data: bytes) -> list[tuple[Frame, cat.Message]]: ...

    def counters(self) -> dict[str, int]: ...


class PlainReceiver:
    def __init__(self, repair: bool) -> None:
        self.decoder = FrameDecoder(repair)

    def feed_messages(self, data: bytes) -> list[tuple[Frame, cat.Message]]:
        return self.decoder.feed_messages(data)

    def counters(self) -> dict[str, int]:
        return self.decoder.counters()


class AuthReceiver:
    def __init__(self, key: bytes, peer_role: int, repair: bool) -> None:
        self.opener = Opener(key, peer_role, repair)
        self.decoder = self.opener.decoder

    def feed_messages(self, data: bytes) -> list[tuple[Frame, cat.Message]]:
        return self.opener.feed_messages(data)

    def counters(self) -> dict[str, int]:
        o = self.opener
        return {**o.decoder.counters(), "unauthenticated": o.unauthenticated, "replayed": o.replayed,
                "auth_payload_errors": o.payload_errors}


@dataclass
class LinkCodec:
    """One side's codec: how it encodes, and a fresh receiver for what the peer sends."""

    role: int
    sealer: Sealer | None
    key: bytes | None
    repair: bool

    @property
    def authenticated(self) -> bool:
        return self.sealer is not None

    def encode(self, msg: cat.Message, seq: int, credit: int = 0, ack: int = 0) -> bytes:
        if self.sealer is None:
            return encode(msg, seq, credit, ack)
        return self.sealer.seal(msg, seq, credit, ack)

    def receiver(self) -> Receiver:
        if self.key is None:
            return PlainReceiver(self.repair)
        peer = cat.ROLE_HLC if self.role == cat.ROLE_LLC else cat.ROLE_LLC
        return AuthReceiver(self.key, peer, self.repair)


def link_codec(link: LinkConfig, role: int) -> LinkCodec:
    """The codec `link` asks for; AuthKeyError (naming the file) if its key cannot be used."""
    if not link.auth_key_file:
        return LinkCodec(role, None, None, link.repair_single_bit)
    key = load_key(link.auth_key_file)
    return LinkCodec(role, Sealer(key, role), key, link.repair_single_bit)
