"""A receiver that also reports every frame it saw, raw, with what became of it (for the log).

`TappedReceiver(receiver, on_frame)` splits the incoming bytes at the 0x00 delimiters itself
and feeds the inner receiver one delimited chunk at a time, so each chunk's fate can be read
off the decoder's counters: decoded ("ok", "repaired"), or refused ("crc", "cobs", "short",
"long", "version", "unknown_type", "payload", and with authentication "unauthenticated",
"replayed"). `on_frame(raw, result, message_type, seq)` gets the chunk with its delimiter.
The messages returned are the inner receiver's, unchanged: tapping never alters decoding.

Not for the tick path: it costs a split and a counter comparison per frame (a period at
115200 bps is one or two frames), which the link thread can afford and the hot decoder
(`FrameDecoder._chunks`) should not carry for everybody.
"""

from __future__ import annotations

from collections.abc import Callable

from protocol import catalog as cat
from protocol.cobs import decode_aligned
from protocol.codec import MAX_ENCODED, Frame
from protocol.wire import Receiver

FrameObserver = Callable[[bytes, str, int, int], None]

# decoder counter -> the result it means, in the order they are checked
_REFUSALS = (
    ("crc_failures", "crc"), ("cobs_errors", "cobs"), ("too_short", "short"), ("too_long", "long"),
    ("version_mismatches", "version"), ("unknown_types", "unknown_type"), ("payload_errors", "payload"),
    ("unauthenticated", "unauthenticated"), ("replayed", "replayed"), ("auth_payload_errors", "payload"),
)


class TappedReceiver:
    def __init__(self, inner: Receiver, on_frame: FrameObserver) -> None:
        self.inner = inner
        self.decoder = inner.decoder
        self.on_frame = on_frame
        self._pending = b""
        # the counters as of the last refusal: a decoded frame changes none of the refusal
        # counters, so only a frame that yields nothing needs the full comparison
        self._last = inner.counters()
        self._repaired = self.decoder.frames_repaired
        self._recovered = self.decoder.frames_recovered

    def counters(self) -> dict[str, int]:
        return self.inner.counters()

    def feed_messages(self, data: bytes) -> list[tuple[Frame, cat.Message]]:
        out: list[tuple[Frame, cat.Message]] = []
        data = self._pending + bytes(data)
        chunks = data.split(b"\x00")
        tail = chunks.pop()
        if len(tail) > MAX_ENCODED:  # an endless run without a delimiter: the decoder counts it
            out += self.inner.feed_messages(tail)
            tail = b""
        self._pending = tail
        decoder = self.decoder
        for chunk in chunks:
            if not chunk:
                out += self.inner.feed_messages(b"\x00")  # an idle delimiter: nothing to report
                continue
            got = self.inner.feed_messages(chunk + b"\x00")
            out += got
            if got:
                repaired, recovered = decoder.frames_repaired, decoder.frames_recovered
                result = ("repaired" if repaired > self._repaired else
                          "recovered" if len(got) > 1 or recovered > self._recovered else "ok")
                if recovered > self._recovered:  # a salvage also counted the bad chunk around it
                    self._last = self.inner.counters()
                self._repaired, self._recovered = repaired, recovered
            else:
                after = self.inner.counters()
                result = _refusal(self._last, after)
                self._last = after
            self.on_frame(chunk + b"\x00", result, *_header(got))
        return out


def _refusal(before: dict[str, int], after: dict[str, int]) -> str:
    for counter, name in _REFUSALS:
        if after.get(counter, 0) > before.get(counter, 0):
            return name
    return "refused"


def _header(got: list[tuple[Frame, cat.Message]]) -> tuple[int, int]:
    if not got:
        return 0, 0
    frame = got[0][0]
    return frame.type_id, frame.seq


def wire_header(wire: bytes) -> tuple[int, int]:
    """(catalog id, seq) of a frame this side just encoded, delimiter included. COBS leaves
    the header bytes in place unless they were 0 (`decode_aligned` indexes like the encoding)."""
    chunk = wire[:-1] if wire.endswith(b"\x00") else wire
    buf = chunk if chunk and chunk[0] == len(chunk) else decode_aligned(chunk)
    if buf is None or len(buf) < 3:
        return 0, 0
    return buf[1] & 0x3F, buf[2]
