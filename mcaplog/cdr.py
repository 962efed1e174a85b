"""ROS 2 message schemas and their CDR codec, generated from one definition per message.

A `MessageDef` is a ROS 2 `.msg` in data: a name ("robot3/Ticks") and fields of primitive type,
each a scalar, a fixed-size array (`type[N]`) or a sequence (`type[]`). From it come the
`ros2msg` schema text Foxglove and `mcap_ros2` read, and an encoder/decoder pair of plain CDR
(XCDR1, little-endian, the rosbag2 default): a 4-byte encapsulation header 00 01 00 00, then
each primitive aligned to its own size (at most 8) from the end of the header, a sequence as a
uint32 count followed by its elements, a string as a uint32 length that counts a trailing NUL.

The encoder is compiled once per message, as Python source (as `protocol.codec` does): the
header and every run of fixed-layout items (scalars, fixed arrays, a sequence's count) whose
alignment is known at compile time become one precompiled `struct.Struct` with its padding as
`x` bytes, a sequence's elements one `Struct` of that length (kept per length), and padding
is computed at run time only where a sequence or string before it left the offset unknown.
Encoding a 1 kB `/llc/ticks` frame is a handful of C calls and no per-field Python call.
`CdrCodec.source` keeps the generated text. Nested messages are not supported (none of ours
needs them).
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
        self._count = len(self.names)
        self.source, self._encode = _compile(message)

    def encode(self, values: Mapping[str, Any] | Sequence[Any]) -> bytes:
        kind = type(values)
        if kind is not tuple and kind is not list and isinstance(values, Mapping):
            values = [values[n] for n in self.names]
        vals: Sequence[Any] = values  # type: ignore[assignment]  # a Mapping was made a list above
        if len(vals) != self._count:
            raise SchemaError(f"{self.message.name}: {len(vals)} values for {self._count} fields")
        try:
            return self._encode(vals)
        except (struct.error, TypeError, OverflowError, UnicodeEncodeError) as exc:
            raise SchemaError(f"{self.message.name}: cannot encode: {exc}") from None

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


_COUNT = struct.Struct("<I")
# padding to `align` of the body offset (after the 4-byte header) at output length L: the
# entry L & (align - 1)
_PADS = {a: tuple(bytes((4 - k) % a) for k in range(a)) for a in (2, 4, 8)}


class _Lengths(dict[int, struct.Struct]):
    """`struct.Struct("<{n}{code}")` by n, made on first use (kept up to MAX_KEPT)."""

    MAX_KEPT = 4096

    def __init__(self, code: str) -> None:
        super().__init__()
        self.code = code

    def __missing__(self, n: int) -> struct.Struct:
        st = struct.Struct(f"<{n}{self.code}")
        if n <= self.MAX_KEPT:
            self[n] = st
        return st


class _Known:
    """What the compiler knows of the body offset: offset = r (mod m), m in 1, 2, 4, 8."""

    def __init__(self, m: int, r: int) -> None:
        self.m, self.r = m, r % m

    def advanced(self, k: int) -> _Known:
        return _Known(self.m, self.r + k)

    def padding(self, size: int) -> int | None:
        """The pad bytes before a `size`-aligned item, if this much is known (else None: the
        generated code pads at run time, after which the offset is `_Known(size, 0)`)."""
        return (-self.r) % size if self.m >= size else None

    def after_elements(self, size: int) -> _Known:
        """After any number (>= 1) of `size`-byte elements, starting aligned to `size`."""
        m = min(self.m, size)
        return _Known(m, self.r)

    def merged(self, other: _Known) -> _Known:
        """What holds on either path."""
        m = min(self.m, other.m)
        while m > 1 and self.r % m != other.r % m:
            m //= 2
        return _Known(m, self.r)


def _compile(message: MessageDef) -> tuple[str, Callable[[Sequence[Any]], bytes]]:
    """`encode(vals) -> bytes` for one message (vals in field order, their count checked by
    the caller), as the generated source and the function. Each field is written as the old
    op-per-field encoder wrote it (tests/test_log_core.py keeps it as the reference): a scalar
    or fixed array aligned to its element size, a sequence as its count aligned to 4, then, if
    it has elements, the elements aligned to their size; a string as its count aligned to 4
    and its UTF-8 bytes and NUL. Items whose offset is known here go into one pending
    `Struct` (padding as `x`); a sequence's elements or a string's bytes end it."""
    ns: dict[str, Any] = {"ENC": ENCAPSULATION, "BYTES_LIKE": (bytes, bytearray, memoryview)}
    for a, pads in _PADS.items():
        ns[f"PAD{a}"] = pads
    lines: list[str] = []
    fmt: list[str] = ["4s"]  # the pending fixed run, from the header on
    args: list[str] = ["ENC"]
    known = _Known(8, 0)
    runs = 0  # the Structs made: `out` exists once there is one

    def run() -> str:
        """The pending run as a call of its own Struct, and a new run."""
        nonlocal fmt, args, runs
        ns[f"S{runs}"] = struct.Struct("<" + "".join(fmt))
        call = f"S{runs}.pack({', '.join(args)})"
        runs += 1
        fmt, args = [], []
        return call

    def flush() -> None:
        if fmt:
            lines.append(f"    out += {run()}" if runs else f"    out = bytearray({run()})")

    def align(size: int) -> None:
        nonlocal known
        if size == 1:
            return
        pad = known.padding(size)
        if pad is not None:
            if pad:
                fmt.append(f"{pad}x")
                known = known.advanced(pad)
        else:
            flush()
            lines.append(f"    out += PAD{size}[len(out) & {size - 1}]")
            known = _Known(size, 0)

    for i, f in enumerate(message.fields):
        v = f"v{i}"
        if f.type == "string":
            lines.append(f"    s{i} = str({v}).encode('utf-8') + b'\\x00'")
            align(4)
            fmt.append("I")
            args.append(f"len(s{i})")
            flush()
            lines.append(f"    out += s{i}")
            known = _Known(1, 0)
            continue
        code, size = PRIMITIVES[f.type]
        if f.length is None:
            align(size)
            fmt.append(code)
            args.append(v)
            known = known.advanced(size)
        elif f.length > 0:
            msg = f"{f.name} needs {f.length} items, got "
            lines += [f"    if len({v}) != {f.length}:",
                      f"        raise TypeError({msg!r} + str(len({v})))"]
            align(size)
            fmt.append(f"{f.length}{code}")
            args.append(f"*{v}")
            known = known.advanced(f.length * size)
        else:
            lines.append(f"    n{i} = len({v})")
            align(4)
            fmt.append("I")
            args.append(f"n{i}")
            known = known.advanced(4)
            flush()
            lines.append(f"    if n{i}:")
            with_items = known
            if size > 4:  # the count left the offset 4-aligned: only 8-byte elements may need more
                pad = known.padding(size)
                if pad is not None:
                    if pad:
                        lines.append(f"        out += {bytes(pad)!r}")
                        with_items = known.advanced(pad)
                else:
                    lines.append(f"        out += PAD{size}[len(out) & {size - 1}]")
                    with_items = _Known(size, 0)
            ns[f"L{i}"] = _Lengths(code)
            packed = f"out += L{i}[n{i}].pack(*{v})"
            if code == "B":  # uint8[] given as bytes (a link frame): copied, not unpacked
                lines += [f"        if isinstance({v}, BYTES_LIKE):", f"            out += {v}",
                          "        else:", f"            {packed}"]
            else:
                lines.append(f"        {packed}")
            known = known.merged(with_items.after_elements(size))
    head = ["def encode(vals):"]
    if message.fields:
        head.append(f"    {''.join(f'v{i}, ' for i in range(len(message.fields)))}= vals")
    if not runs:  # one fixed run: no bytearray
        lines.append(f"    return {run()}")
    else:
        flush()
        lines.append("    return bytes(out)")
    source = "\n".join(head + lines) + "\n"
    exec(compile(source, f"<mcaplog.cdr {message.name}>", "exec"), ns)
    encode: Callable[[Sequence[Any]], bytes] = ns["encode"]
    return source, encode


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
