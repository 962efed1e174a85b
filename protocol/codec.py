"""Frames and messages on the wire: encode, decode, and the streaming frame decoder.

    wire = COBS(body) + b"\\x00"          body = header(3) + payload(0..200) + CRC(2, big-endian)
    header[0] = version << 6 | type id     header[1] = seq       header[2] = credit << 4 | ack
    CRC = CRC-16/CCITT-FALSE over header + payload, continued over SCHEMA_HASH (4 bytes, BE)

`encode(msg, seq, credit, ack)` gives the complete wire bytes of one message (the LLC's hot
path). `FrameDecoder` takes bytes as they come off the line, in any pieces, and returns
the good frames (`feed`) or the good frames with their messages (`feed_messages`); it never
raises on bad input, it counts it. The CRC is checked before anything else of a frame is
looked at. `decode_frame` and `decode_message` are the strict, raising forms of one step
each. The per-message payload codecs are compiled once, at import, from the catalog.
"""

from __future__ import annotations

import random
import statistics
import struct
import time
import types
from binascii import crc_hqx
from collections.abc import Callable
from typing import Any, NamedTuple

from protocol.catalog import (
    CHANNELS,
    CRC_SIZE,
    HEADER_SIZE,
    MAX_PAYLOAD,
    MAX_TYPE_ID,
    MESSAGES,
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    Message,
    MessageSpec,
    SensorFrame,
    message_spec,
    wire_overhead,
)
from protocol.cobs import decode as cobs_decode
from protocol.cobs import decode_aligned, max_encoded_size
from protocol.errors import (
    CrcError,
    DecodeError,
    EncodeError,
    FieldDecodeError,
    FrameTooLong,
    FrameTooShort,
    PayloadLengthError,
    UnknownMessageType,
    VersionMismatch,
)
from protocol.fields import TEXT, FieldSpec, packer, unpacker
from protocol.repair import repair

CRC_INIT = 0xFFFF
SCHEMA_BYTES = SCHEMA_HASH.to_bytes(4, "big")
MIN_BODY = HEADER_SIZE + CRC_SIZE
MAX_BODY = MIN_BODY + MAX_PAYLOAD
MIN_ENCODED = MIN_BODY + 1  # a body below 254 bytes always takes exactly one COBS code byte more
MAX_ENCODED = max_encoded_size(MAX_BODY)
MAX_FRAME = MAX_ENCODED + 1  # wire bytes of the longest frame, delimiter included
FRAME_OVERHEAD = wire_overhead()


class Frame(NamedTuple):
    """One frame that passed its CRC; `payload` is not decoded yet."""

    type_id: int
    seq: int
    credit: int
    ack: int
    payload: bytes


def frame_crc(header_and_payload: bytes, schema: bytes = SCHEMA_BYTES) -> int:
    """The CRC a frame carries: over header and payload, then over the schema hash."""
    return crc_hqx(schema, crc_hqx(header_and_payload, CRC_INIT))


# --- per-message payload codecs ------------------------------------------------------------

class _Codec(NamedTuple):
    spec: MessageSpec
    header0: int
    pack: Callable[[Any], bytes]
    unpack: Callable[[bytes], Any]
    source: str


def _diagnose(spec: MessageSpec, msg: Any) -> EncodeError:
    """The exact reason the fast path refused `msg` (slow: runs only on the way to raising)."""
    for f in spec.fields:
        value = getattr(msg, f.name)
        problem = f.problem(value)
        if problem:
            return EncodeError(spec.name, f.name, value, problem)
    return EncodeError(spec.name, None, msg, "cannot be packed")


def _refused(f: FieldSpec, var: str, ns: dict[str, Any]) -> str | None:
    """A Python expression true when scalar `var` is not allowed in `f`, or None when the
    struct code alone is exact. Ranges are chained comparisons, so NaN (false to every
    comparison) is refused like ±inf."""
    if not f.narrowed:
        return None
    if f.bits:
        return f"{var} & {~f.mask}"
    if f.exclusive:
        ns[f"allowed_{f.name}"] = frozenset(k for k, _ in f.values)
        return f"{var} not in allowed_{f.name}"
    within = f"{f.lo!r} <= {var} <= {f.hi!r}"
    if f.values:
        ns[f"also_{f.name}"] = frozenset(k for k, _ in f.values)
        return f"not ({within} or {var} in also_{f.name})"
    return f"not {within}"


def _compile(spec: MessageSpec) -> _Codec:
    """Compile `pack(msg) -> payload` and `unpack(payload) -> msg` for one message.

    The two functions are generated as Python source from the spec and compiled once, as
    dataclasses and namedtuple do: the result is straight-line code with one struct call for
    the scalars and one call per array, no loop over the fields and no per-field dispatch.
    `_Codec.source` keeps the text for reading and debugging.
    """
    fixed = [f for f in spec.fields if f.type is not TEXT]
    scalars = [f for f in fixed if f.count is None]
    ns: dict[str, Any] = {
        "PayloadLengthError": PayloadLengthError, "FieldDecodeError": FieldDecodeError,
        "struct_error": struct.error, "diagnose": _diagnose, "spec": spec, "build": spec.cls,
        "new": object.__new__,
        "pack_struct": struct.Struct(">" + "".join(f.struct_code for f in fixed)),
        # unpacking skips the array bytes ('Nx'): arrays are parsed from their own slices
        "scalar_struct": struct.Struct(">" + "".join(f.struct_code if f.count is None else f"{f.size}x"
                                                     for f in fixed)),
    }
    name, size = spec.name, spec.fixed_size
    pack_args, checks = [], []
    for f in fixed:
        if f.count is None:
            pack_args.append(f"m.{f.name}")
            refused = _refused(f, f"m.{f.name}", ns)
            if refused:
                checks.append(f"        if {refused}:\n            raise ValueError")
        else:
            ns[f"pack_{f.name}"] = packer(f)
            pack_args.append(f"pack_{f.name}(m.{f.name})")
    lines = ["def pack(m):", "    try:", *checks,
             f"        payload = pack_struct.pack({', '.join(pack_args)})"]
    if spec.text:
        ns["pack_text"] = packer(spec.text)
        lines.append(f"        payload += pack_text(m.{spec.text.name})")
    lines += ["    except (ValueError, TypeError, OverflowError, struct_error):",
              "        raise diagnose(spec, m) from None", "    return payload", "",
              "def unpack(payload):", "    n = len(payload)"]
    if spec.text:
        lines += [f"    if n < {size}:", f"        raise PayloadLengthError({name!r}, {size}, n, 'at least')",
                  f"    if n > {spec.max_payload}:",
                  f"        raise PayloadLengthError({name!r}, {spec.max_payload}, n, 'at most')"]
    else:
        lines += [f"    if n != {size}:", f"        raise PayloadLengthError({name!r}, {size}, n)"]
    if scalars:
        lines.append(f"    {''.join(f'v_{f.name}, ' for f in scalars)}= scalar_struct.unpack_from(payload)")
    for f in scalars:
        refused = _refused(f, f"v_{f.name}", ns)
        if refused:
            args = f"{name!r}, {f.name!r}, v_{f.name}, {'allowed: ' + f.range_text()!r}"
            lines += [f"    if {refused}:", f"        raise FieldDecodeError({args})"]
    offset = 0
    parsed = [*fixed, spec.text] if spec.text else fixed
    for f in parsed:
        if f.count is not None:
            end = "" if f.type is TEXT else offset + f.size
            ns[f"parse_{f.name}"] = unpacker(f)
            piece = f"payload[{offset}:{end}]"
            lines += ["    try:", f"        v_{f.name} = parse_{f.name}({piece})",
                      "    except ValueError as e:",
                      f"        raise FieldDecodeError({name!r}, {f.name!r}, {piece}, str(e)) from None"]
        offset += f.size
    slots = [getattr(spec.cls, f.name, None) for f in parsed]
    if all(isinstance(d, types.MemberDescriptorType) for d in slots):
        # Slotted and frozen: fill the slots through their descriptors, which skips the frozen
        # __setattr__ the dataclass __init__ goes through (half the cost of building). Catalog
        # messages have no __post_init__ to miss: every check is in the spec, done above.
        lines.append("    m = new(build)")
        for f, d in zip(parsed, slots, strict=True):
            ns[f"set_{f.name}"] = d.__set__  # type: ignore[union-attr]
            lines.append(f"    set_{f.name}(m, v_{f.name})")
        lines.append("    return m")
    else:
        lines.append(f"    return build({', '.join(f'v_{f.name}' for f in parsed)})")
    source = "\n".join(lines) + "\n"
    exec(compile(source, f"<protocol.codec {name}>", "exec"), ns)
    return _Codec(spec, PROTOCOL_VERSION << 6 | spec.type_id, ns["pack"], ns["unpack"], source)


_BY_CLASS: dict[type, _Codec] = {cls: _compile(message_spec(cls)) for cls in MESSAGES.values()}
_UNPACK: dict[int, Callable[[bytes], Any]] = {c.spec.type_id: c.unpack for c in _BY_CLASS.values()}
_PAYLOAD_RANGE = {c.spec.type_id: (c.spec.min_payload, c.spec.max_payload) for c in _BY_CLASS.values()}


# --- frames -----------------------------------------------------------------------------

def _stuff(body: bytes) -> bytes:
    """COBS for a body below 254 bytes (no 0xFF blocks possible), plus the delimiter."""
    out = bytearray()
    for block in body.split(b"\x00"):
        out.append(len(block) + 1)
        out += block
    out.append(0)
    return bytes(out)


def _header_error(name: str, seq: Any, credit: Any, ack: Any) -> EncodeError:
    for field, value, hi in (("seq", seq, 0xFF), ("credit", credit, 15), ("ack", ack, 15)):
        if isinstance(value, bool) or not isinstance(value, int):
            return EncodeError(name, field, value, f"expected an int, got {type(value).__name__}")
        if not 0 <= value <= hi:
            return EncodeError(name, field, value, f"outside 0..{hi}")
    return EncodeError(name, None, (seq, credit, ack), "bad header")


def encode(msg: object, seq: int, credit: int = 0, ack: int = 0) -> bytes:
    """The complete wire bytes of `msg` (COBS + delimiter); EncodeError naming what is wrong
    (also for an object that is not a catalog message, hence `object`)."""
    try:
        codec = _BY_CLASS[msg.__class__]
    except KeyError:
        raise EncodeError(type(msg).__name__, None, msg, "not a catalog message") from None
    payload = codec.pack(msg)
    try:
        if not (0 <= seq <= 0xFF and 0 <= credit <= 15 and 0 <= ack <= 15):
            raise ValueError
        body = bytes((codec.header0, seq, credit << 4 | ack)) + payload
    except (ValueError, TypeError):
        raise _header_error(codec.spec.name, seq, credit, ack) from None
    crc = crc_hqx(SCHEMA_BYTES, crc_hqx(body, CRC_INIT))
    return _stuff(body + bytes((crc >> 8, crc & 0xFF)))


def payload_of(msg: Message) -> bytes:
    """The payload bytes of `msg` alone (what `encode` frames); EncodeError as for `encode`."""
    try:
        codec = _BY_CLASS[msg.__class__]
    except KeyError:
        raise EncodeError(type(msg).__name__, None, msg, "not a catalog message") from None
    payload: bytes = codec.pack(msg)
    return payload


def encode_frame(frame: Frame) -> bytes:
    """Wire bytes of a raw frame: any type id 0..63, even one this catalog does not have."""
    t, seq, credit, ack, payload = frame
    if not 0 <= t <= MAX_TYPE_ID:
        raise EncodeError("frame", "type_id", t, f"outside 0..{MAX_TYPE_ID}")
    if len(payload) > MAX_PAYLOAD:
        raise EncodeError("frame", "payload", len(payload), f"more than {MAX_PAYLOAD} bytes")
    try:
        if not (0 <= seq <= 0xFF and 0 <= credit <= 15 and 0 <= ack <= 15):
            raise ValueError
        body = bytes((PROTOCOL_VERSION << 6 | t, seq, credit << 4 | ack)) + payload
    except (ValueError, TypeError):
        raise _header_error("frame", seq, credit, ack) from None
    crc = frame_crc(body)
    return _stuff(body + bytes((crc >> 8, crc & 0xFF)))


def decode_frame(data: bytes) -> Frame:
    """One frame from its wire bytes (the trailing 0x00 optional); raises the DecodeError
    subclass that says why not. Does not check the type id against the catalog."""
    if data.endswith(b"\x00"):
        data = data[:-1]
    if len(data) > MAX_ENCODED:
        raise FrameTooLong(MAX_ENCODED, len(data))
    body = cobs_decode(data)
    if len(body) < MIN_BODY:
        raise FrameTooShort(MIN_BODY, len(body))
    m = len(body) - CRC_SIZE
    expected, actual = frame_crc(body[:m]), int.from_bytes(body[m:], "big")
    if expected != actual:
        raise CrcError(expected, actual)
    if body[0] >> 6 != PROTOCOL_VERSION:
        raise VersionMismatch(PROTOCOL_VERSION, body[0] >> 6)
    return Frame(body[0] & 0x3F, body[1], body[2] >> 4, body[2] & 0x0F, body[3:m])


def decode_message(frame: Frame) -> Message:
    """The message a frame carries; UnknownMessageType, PayloadLengthError, FieldDecodeError."""
    try:
        unpack = _UNPACK[frame.type_id]
    except KeyError:
        raise UnknownMessageType(frame.type_id) from None
    message: Message = unpack(frame.payload)
    return message


def wire_size(msg: Message) -> int:
    """Bytes `msg` takes on the wire, framing included (its payload is not validated)."""
    spec = message_spec(msg)
    if spec.fixed_wire_size is not None:
        return spec.fixed_wire_size
    return len(_BY_CLASS[type(msg)].pack(msg)) + FRAME_OVERHEAD


# --- the streaming decoder ------------------------------------------------------------------

_new_frame = tuple.__new__


def _candidate(enc: bytes) -> Frame | None:
    """`enc` as a frame if it is a complete valid one of a known type and size, else None."""
    n = len(enc)
    if not MIN_ENCODED <= n <= MAX_ENCODED:
        return None
    buf = decode_aligned(enc)
    if buf is None:
        return None
    m = n - CRC_SIZE
    if crc_hqx(SCHEMA_BYTES, crc_hqx(buf[1:m], CRC_INIT)) != buf[m] << 8 | buf[m + 1]:
        return None
    t = buf[1] & 0x3F
    limits = _PAYLOAD_RANGE.get(t)
    if buf[1] >> 6 != PROTOCOL_VERSION or limits is None or not limits[0] <= m - 4 <= limits[1]:
        return None
    return Frame(t, buf[2], buf[3] >> 4, buf[3] & 0x0F, buf[4:m])


def _recover(chunk: bytes) -> tuple[list[Frame], int]:
    """Good frames inside a bad chunk, and how many of its bytes they account for.

    A chunk fails when bytes were lost, inserted or changed. Two cases still hold intact
    frames: a frame whose delimiter was lost or corrupted runs into the next one (the first
    frame is a prefix whose COBS code chain lands exactly where its delimiter should be), and
    garbage without a 0x00 runs into the next frame (which is then a suffix whose code chain
    lands exactly on the chunk's end). Only code-chain landing points are tried, each by its
    CRC, so this costs a few candidate checks per bad chunk; it runs only for bad chunks.
    """
    found: list[Frame] = []
    used = 0
    while len(chunk) >= MIN_ENCODED:
        n, p = len(chunk), 0
        while p < n and p <= MAX_ENCODED:  # prefix: each landing point of the chain from 0
            p += chunk[p]
            if MIN_ENCODED <= p <= min(n, MAX_ENCODED):
                frame = _candidate(chunk[:p])
                if frame is not None:
                    # What follows is the next frame (its delimiter was lost) or a corrupted
                    # delimiter and then the next frame, which the suffix search finds.
                    found.append(frame)
                    used += p
                    chunk = chunk[p:]
                    break
        else:
            # suffix: positions whose chain lands exactly on the end, longest candidate first
            lo = max(1, n - MAX_ENCODED)
            lands = bytearray(n + 1)
            lands[n] = 1
            for s in range(n - 1, lo - 1, -1):
                t = s + chunk[s]
                if t <= n and lands[t]:
                    lands[s] = 1
            for s in range(lo, n - MIN_ENCODED + 1):
                if lands[s]:
                    frame = _candidate(chunk[s:])
                    if frame is not None:
                        found.append(frame)
                        used += n - s + 1
                        break
            break
    return found, used


class FrameDecoder:
    """Frames from a byte stream fed in pieces of any size. Never raises on bad input.

    Counters (totals since creation): `frames_good` frames returned; `crc_failures`,
    `cobs_errors`, `too_short`, `too_long` (a frame, or a run without 0x00, longer than
    MAX_ENCODED) are bad chunks between delimiters; `version_mismatches` and `unknown_types`
    are frames with a valid CRC that are not ours; `payload_errors` are frames whose payload
    does not decode (counted by `feed_messages` only); `frames_recovered` are good frames
    found inside bad chunks (also in `frames_good`); `bytes_discarded` are the bytes of
    everything refused. Memory is bounded: at most MAX_ENCODED bytes wait for a delimiter.
    With `repair`, a frame that fails its CRC by one flipped bit is put right
    (`protocol.repair`) and counted in `frames_repaired` (and `frames_good`), not as a failure.
    """

    COUNTERS = ("frames_good", "crc_failures", "bytes_discarded", "cobs_errors", "too_long", "too_short",
                "version_mismatches", "unknown_types", "payload_errors", "frames_recovered",
                "frames_repaired")

    def __init__(self, repair: bool = False) -> None:
        self.repair = repair  # put one-bit errors right from the CRC syndrome (protocol.repair)
        self.frames_repaired = 0
        self.frames_good = self.crc_failures = self.bytes_discarded = self.cobs_errors = 0
        self.too_long = self.too_short = self.version_mismatches = self.unknown_types = 0
        self.payload_errors = self.frames_recovered = 0
        self._pending = b""  # bytes after the last delimiter, at most MAX_ENCODED
        self._overlong = False  # the pending run already overflowed (and was counted)

    def counters(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.COUNTERS}

    @property
    def pending(self) -> int:
        """Bytes held waiting for their delimiter."""
        return len(self._pending)

    def feed(self, data: bytes) -> list[Frame]:
        """The good frames completed by `data`."""
        out: list[Any] = []
        self._scan(data, out, False)
        return out

    def feed_messages(self, data: bytes) -> list[tuple[Frame, Message]]:
        """The good frames completed by `data`, each with its decoded message; a frame whose
        payload does not decode is counted in `payload_errors` and left out."""
        out: list[Any] = []
        self._scan(data, out, True)
        return out

    def _scan(self, data: bytes, out: list[Any], decode: bool) -> None:
        if data.__class__ is not bytes:
            data = bytes(data)  # a bytearray would split into bytearrays: payloads stay bytes
        chunks = data.split(b"\x00")
        tail = chunks.pop()  # after the last delimiter: incomplete
        if chunks:
            if self._pending:
                chunks[0] = self._pending + chunks[0]
                self._pending = b""
            if self._overlong:  # the end of a run already counted as too long
                self._overlong = False
                self.frames_good += self._salvage(chunks[0], out, decode)
                chunks[0] = b""
            self._chunks(chunks, out, decode)
        if tail:
            pending = self._pending + tail
            excess = len(pending) - MAX_ENCODED
            if excess > 0:  # keep only what could still end as a frame: the newest bytes
                if not self._overlong:
                    self.too_long += 1
                    self._overlong = True
                self.bytes_discarded += excess
                pending = pending[excess:]
            self._pending = pending

    def _chunks(self, chunks: list[bytes], out: list[Any], decode: bool) -> None:
        """The hot loop: one pass per chunk, everything inline. A chunk is indexed as its
        encoding: byte 0 the first COBS code, 1..3 the header, n-2..n-1 the CRC."""
        crc, schema, init, version = crc_hqx, SCHEMA_BYTES, CRC_INIT, PROTOCOL_VERSION
        unpackers, new, append, good = _UNPACK, _new_frame, out.append, 0
        for chunk in chunks:
            n = len(chunk)
            if not n:
                continue  # idle delimiter
            if n < MIN_ENCODED:
                self.too_short += 1
                self.bytes_discarded += n + 1
                continue
            if n > MAX_ENCODED:
                self.too_long += 1
                good += self._salvage(chunk, out, decode)
                continue
            if chunk[0] == n:
                buf = chunk  # no 0x00 in the body: nothing to undo
            else:
                unstuffed = decode_aligned(chunk)
                if unstuffed is None:
                    self.cobs_errors += 1
                    good += self._salvage(chunk, out, decode)
                    continue
                buf = unstuffed
            m = n - 2
            if crc(schema, crc(buf[1:m], init)) != buf[m] << 8 | buf[n - 1]:
                fixed = repair(buf, chunk) if self.repair else None
                if fixed is None:
                    self.crc_failures += 1
                    good += self._salvage(chunk, out, decode)
                    continue
                buf = fixed
                self.frames_repaired += 1
            h0 = buf[1]
            unpack = unpackers.get(h0 & 0x3F)
            if h0 >> 6 != version or unpack is None:
                if h0 >> 6 != version:
                    self.version_mismatches += 1
                else:
                    self.unknown_types += 1
                self.bytes_discarded += n + 1
                continue
            h2 = buf[3]
            frame = new(Frame, (h0 & 0x3F, buf[2], h2 >> 4, h2 & 0x0F, buf[4:m]))
            if decode:
                try:
                    append((frame, unpack(frame[4])))
                except DecodeError:
                    self.payload_errors += 1
                    self.bytes_discarded += n + 1
                    continue
            else:
                append(frame)
            good += 1
        self.frames_good += good

    def _salvage(self, chunk: bytes, out: list[Any], decode: bool) -> int:
        """A bad chunk (already counted): keep the intact frames inside it, discard the rest.
        Returns how many frames it added to `out`."""
        found, used = _recover(chunk)
        self.frames_recovered += len(found)
        self.bytes_discarded += len(chunk) + 1 - used
        added = 0
        for frame in found:
            if decode:
                try:
                    out.append((frame, _UNPACK[frame.type_id](frame.payload)))
                except DecodeError:
                    self.payload_errors += 1
                    self.bytes_discarded += len(frame.payload) + FRAME_OVERHEAD
                    continue
            else:
                out.append(frame)
            added += 1
        return added


# --- measurement (for `robot3 bench protocol`; no test depends on speed) --------------------

def sensor_stream(frames: int, seed: int = 1) -> bytes:
    """`frames` sensor frames with pseudo-random counts, concatenated as on the wire."""
    rng = random.Random(seed)
    out = []
    for i in range(frames):
        counts = tuple(rng.randrange(4096) for _ in range(CHANNELS))
        out.append(encode(SensorFrame(tick=(i * 100) & 0xFFFFFFFF, counts=counts), i & 0xFF, 8, i & 0x0F))
    return b"".join(out)


def measure_decode_rate(frames: int = 20000) -> float:
    """Sensor frames decoded per second by `FrameDecoder.feed_messages` from one long byte
    string (COBS, CRC and the 42 counts unpacked to ints, the messages built), median of 3.

    One untimed pass first checks the result and warms the allocator: the first run of a
    process otherwise also pays for the memory the results take from the OS (page faults
    cost a VM far more than the decoding). Results are dropped between runs for the same
    reason. The cyclic GC stays on, as in the HLC.
    """
    stream = sensor_stream(frames)
    got = FrameDecoder().feed_messages(stream)
    if len(got) != frames:
        raise RuntimeError(f"decoded {len(got)} of {frames} frames")
    del got
    rates = []
    for _ in range(3):
        decoder = FrameDecoder()
        t0 = time.perf_counter()
        decoder.feed_messages(stream)
        rates.append(frames / (time.perf_counter() - t0))
    return statistics.median(rates)


def measure_encode_rate(frames: int = 20000) -> float:
    """Sensor frames encoded per second by `encode` (median of 3 runs)."""
    rng = random.Random(2)
    msgs = [SensorFrame(tick=i, counts=tuple(rng.randrange(4096) for _ in range(CHANNELS)))
            for i in range(frames)]
    rates = []
    for _ in range(3):
        t0 = time.perf_counter()
        for i, m in enumerate(msgs):
            encode(m, i & 0xFF, 8, 3)
        rates.append(frames / (time.perf_counter() - t0))
    return statistics.median(rates)
