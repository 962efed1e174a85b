"""ROS 2 message schemas and their CDR codec, generated from one definition per message.

A `MessageDef` is a ROS 2 `.msg` in data: a name ("robot3/Ticks") and fields of primitive type,
each a scalar, a fixed-size array (`type[N]`) or a sequence (`type[]`). From it come the
`ros2msg` schema text Foxglove and `mcap_ros2` read, and an encoder/decoder pair of plain CDR
(XCDR1, little-endian, the rosbag2 default): a 4-byte encapsulation header 00 01 00 00, then
each primitive aligned to its own size (at most 8) from the end of the header, a sequence as a
uint32 count followed by its elements, a string as a uint32 length that counts a trailing NUL.

The encoder is compiled once per message: runs of scalars become one precompiled
`struct.Struct`, arrays one `struct.pack` of the run, so encoding a 1 kB `/llc/ticks` frame is
a handful of C calls. Nested messages are not supported (none of ours needs them).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from mcaplog.errors import SchemaError

# ros2msg primitive -> (struct code, size)
PRIMITIVES: dict[str, tuple[str, int]] = {
    "bool": ("?", 1),
    "int8": ("b", 1), "uint8": ("B", 1), "int16": ("h", 2), "uint16": ("H", 2),
    "int32": ("i", 4), "uint32": ("I", 4), "int64": ("q", 8), "uint64": ("Q", 8),
    "float32": ("f", 4), "float64": ("d", 8),
}
ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little-endian


@dataclass(frozen=True)
class Field:
    """One field. `length`: None = scalar, 0 = sequence (`type[]`), N = fixed array (`type[N]`)."""

    name: str
    type: str  # a PRIMITIVES key or "string"
    length: int | None = None
    comment: str = ""

    def __post_init__(self) -> None:
        if self.type != "string" and self.type not in PRIMITIVES:
            raise SchemaError(f"field {self.name}: unknown type {self.type!r}")
        if self.length is not None and self.length < 0:
            raise SchemaError(f"field {self.name}: negative length {self.length}")
        if self.type == "string" and self.length is not None:
            raise SchemaError(f"field {self.name}: string arrays are not supported")

    @property
    def declaration(self) -> str:
        suffix = "" if self.length is None else ("[]" if self.length == 0 else f"[{self.length}]")
        return f"{self.type}{suffix} {self.name}"


@dataclass(frozen=True)
class MessageDef:
    name: str
    fields: tuple[Field, ...]
    description: str = ""

    def ros2msg(self) -> str:
        """The schema text (`ros2msg` encoding): one declaration per line, comments kept."""
        lines = []
        for f in self.fields:
            lines.append(f"{f.declaration:<28}# {f.comment}" if f.comment else f.declaration)
        return "\n".join(lines) + "\n"

    def codec(self) -> CdrCodec:
        return CdrCodec(self)


def _pad(offset: int, align: int) -> int:
    return (-offset) % align


class CdrCodec:
    """Encode a mapping (or a tuple in field order) of one message to CDR bytes, and back."""

    def __init__(self, message: MessageDef) -> None:
        self.message = message
        self.names = tuple(f.name for f in message.fields)
        self._ops = _compile(message.fields)

    def encode(self, values: Mapping[str, Any] | Sequence[Any]) -> bytes:
        vals = [values[n] for n in self.names] if isinstance(values, Mapping) else values
        if len(vals) != len(self.names):
            raise SchemaError(f"{self.message.name}: {len(vals)} values for {len(self.names)} fields")
        out = bytearray(ENCAPSULATION)
        try:
            for op in self._ops:
                op(out, vals)
        except (struct.error, TypeError, OverflowError, UnicodeEncodeError) as exc:
            raise SchemaError(f"{self.message.name}: cannot encode: {exc}") from None
        return bytes(out)

    def decode(self, data: bytes | memoryview) -> dict[str, Any]:
        buf = memoryview(data)
        if bytes(buf[:4]) != ENCAPSULATION:
            raise SchemaError(f"{self.message.name}: not little-endian CDR "
                              f"(header {bytes(buf[:4]).hex() or 'missing'}, expected {ENCAPSULATION.hex()})")
        body = buf[4:]
        pos = 0
        result: dict[str, Any] = {}
        try:
            for f in self.message.fields:
                pos = _decode_field(f, body, pos, result)
        except struct.error as exc:
            raise SchemaError(f"{self.message.name}: truncated at field {f.name} (byte {pos + 4} "
                              f"of {len(buf)}): {exc}") from None
        if pos != len(body):
            raise SchemaError(f"{self.message.name}: {len(body) - pos} bytes left after the last field")
        return result


Op = Callable[[bytearray, Sequence[Any]], None]


def _compile(fields: Sequence[Field]) -> list[Op]:
    """Ops that append each field to the output. A run of fixed-size scalars whose alignment
    is known at compile time would allow a single Struct; alignment depends on the offset at
    run time only after a sequence or string, so each op pads from the current length."""
    ops: list[Op] = []
    for i, f in enumerate(fields):
        if f.type == "string":
            ops.append(_string_op(i))
            continue
        code, size = PRIMITIVES[f.type]
        if f.length is None:
            ops.append(_scalar_op(i, struct.Struct("<" + code), size))
        elif f.length == 0:
            ops.append(_sequence_op(i, code, size))
        else:
            ops.append(_array_op(i, code, size, f.length, f.name))
    return ops


def _scalar_op(i: int, st: struct.Struct, size: int) -> Op:
    pack = st.pack

    def op(out: bytearray, vals: Sequence[Any]) -> None:
        out += bytes(_pad(len(out) - 4, size))
        out += pack(vals[i])
    return op


_COUNT = struct.Struct("<I")


def _sequence_op(i: int, code: str, size: int) -> Op:
    raw_bytes = code == "B"  # uint8[] given as bytes (a link frame): copied, not unpacked

    def op(out: bytearray, vals: Sequence[Any]) -> None:
        items = vals[i]
        n = len(items)
        out += bytes(_pad(len(out) - 4, 4))
        out += _COUNT.pack(n)
        if n:
            out += bytes(_pad(len(out) - 4, size))
            if raw_bytes and isinstance(items, (bytes, bytearray, memoryview)):
                out += items
            else:
                out += struct.pack(f"<{n}{code}", *items)
    return op


def _array_op(i: int, code: str, size: int, length: int, name: str) -> Op:
    st = struct.Struct(f"<{length}{code}")

    def op(out: bytearray, vals: Sequence[Any]) -> None:
        items = vals[i]
        if len(items) != length:
            raise TypeError(f"{name} needs {length} items, got {len(items)}")
        out += bytes(_pad(len(out) - 4, size))
        out += st.pack(*items)
    return op


def _string_op(i: int) -> Op:
    def op(out: bytearray, vals: Sequence[Any]) -> None:
        raw = str(vals[i]).encode("utf-8")
        out += bytes(_pad(len(out) - 4, 4))
        out += _COUNT.pack(len(raw) + 1)
        out += raw + b"\x00"
    return op


def _decode_field(f: Field, body: memoryview, pos: int, result: dict[str, Any]) -> int:
    if f.type == "string":
        pos += _pad(pos, 4)
        n = int(_COUNT.unpack_from(body, pos)[0])
        pos += 4
        if n < 1 or pos + n > len(body) or body[pos + n - 1] != 0:
            raise struct.error(f"bad string length {n}")
        result[f.name] = bytes(body[pos:pos + n - 1]).decode("utf-8", errors="replace")
        return pos + n
    code, size = PRIMITIVES[f.type]
    if f.length is None:
        pos += _pad(pos, size)
        (result[f.name],) = struct.unpack_from("<" + code, body, pos)
        return pos + size
    if f.length == 0:
        pos += _pad(pos, 4)
        n = int(_COUNT.unpack_from(body, pos)[0])
        pos += 4
        if n and n * size > len(body) - pos:
            raise struct.error(f"sequence of {n} does not fit in {len(body) - pos} bytes")
        if n:
            pos += _pad(pos, size)
    else:
        n = f.length
        pos += _pad(pos, size)
    result[f.name] = list(struct.unpack_from(f"<{n}{code}", body, pos))
    return pos + n * size
