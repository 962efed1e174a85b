"""Wire types and field specs: what a catalog field is on the wire, and its compiled codecs.

A catalog message is a frozen dataclass whose fields carry a `FieldSpec` in their metadata:

    counts: tuple[int, ...] = field(metadata=wire(U12, CHANNELS, unit="count", doc="..."))

`wire()` returns that metadata. A spec knows its wire type, element count (None = scalar),
unit, allowed range and named values; from it this module derives the per-field pack and
unpack functions the codec strings together (codec.py), the range text in the docs
(docgen.py) and the line of the schema hash (catalog.py).

All multi-byte values are big-endian. Three special layouts:
- u12 arrays of n values (n even): 12 bits each, so two values per 3 bytes, as two planes:
  first the low bytes of all n values in order, then n/2 bytes where byte k holds the high
  nibbles of value k (bits 7..4) and of value k + n/2 (bits 3..0). Planes rather than
  3-byte groups because then unpacking is two slices, two table lookups (`translate`) and
  one struct call, with no per-value Python code: this is the sensor frame's hot path, and
  measured 0.4 µs (decode) and 0.9 µs (encode) faster per frame than 3-byte groups.
- pct arrays: one u8 per value, 0..100 (duty cycles in whole percent).
- text: the rest of the payload, UTF-8; only as the last field.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

F16_MAX = 65504.0  # the largest finite IEEE 754 half
F32_MAX = struct.unpack(">f", b"\x7f\x7f\xff\xff")[0]
U12_MAX = 0xFFF
WIRE_KEY = "robot3.wire"  # the dataclass-field metadata key holding a FieldSpec


@dataclass(frozen=True)
class WireType:
    """One wire type: `code` is its struct code ("" for the packed and variable layouts)."""

    name: str
    code: str
    size: int  # bytes per value (u12: 0, it is packed two per three bytes; text: 0)
    lo: float
    hi: float
    is_float: bool
    doc: str


U8 = WireType("u8", "B", 1, 0, 0xFF, False, "unsigned 8-bit")
U16 = WireType("u16", "H", 2, 0, 0xFFFF, False, "unsigned 16-bit, big-endian")
U32 = WireType("u32", "I", 4, 0, 0xFFFF_FFFF, False, "unsigned 32-bit, big-endian")
U64 = WireType("u64", "Q", 8, 0, 0xFFFF_FFFF_FFFF_FFFF, False, "unsigned 64-bit, big-endian")
I16 = WireType("i16", "h", 2, -0x8000, 0x7FFF, False, "two's complement 16-bit, big-endian")
I32 = WireType("i32", "i", 4, -0x8000_0000, 0x7FFF_FFFF, False, "two's complement 32-bit, big-endian")
F32 = WireType("f32", "f", 4, -F32_MAX, F32_MAX, True, "IEEE 754 single, big-endian; finite only")
F16 = WireType("f16", "e", 2, -F16_MAX, F16_MAX, True,
               "IEEE 754 half, big-endian; finite only, |x| <= 65504, rounded to the nearest half")
U12 = WireType("u12", "", 0, 0, U12_MAX, False, "12-bit unsigned, arrays only: two values in 3 bytes (below)")
PCT = WireType("pct", "B", 1, 0, 100, False, "whole percent 0..100 in one byte")
TEXT = WireType("text", "", 0, 0, 0, False, "UTF-8, the rest of the payload; last field only")
WIRE_TYPES = (U8, U16, U32, U64, I16, I32, F32, F16, U12, PCT, TEXT)

def _names(values: Mapping[int, str] | None) -> tuple[tuple[int, str], ...]:
    return tuple(sorted(values.items())) if values else ()


@dataclass(frozen=True)
class FieldSpec:
    """A field's wire description. `lo`/`hi` are the effective range (the type's unless narrowed);
    for text, `count` is the most bytes it may take."""

    name: str
    type: WireType
    count: int | None
    unit: str
    doc: str
    lo: float
    hi: float
    values: tuple[tuple[int, str], ...] = ()  # named values; when `exclusive`, the only ones allowed
    exclusive: bool = False
    bits: tuple[tuple[int, str], ...] = ()  # named bits of a bitmask; no other bit may be set

    @property
    def size(self) -> int:
        """Bytes on the wire (0 for text, whose size varies)."""
        if self.type is TEXT:
            return 0
        n = 1 if self.count is None else self.count
        return n * 3 // 2 if self.type is U12 else n * self.type.size

    @property
    def struct_code(self) -> str:
        """This field's piece of the message's struct format (arrays travel as one bytes item)."""
        return self.type.code if self.count is None else f"{self.size}s"

    @property
    def mask(self) -> int:
        return sum(1 << b for b, _ in self.bits)

    @property
    def narrowed(self) -> bool:
        """True if the struct code alone would let a wrong value through."""
        t = self.type
        return bool(t.is_float or self.exclusive or self.bits or self.lo != t.lo or self.hi != t.hi)

    def allows(self, v: Any) -> bool:
        """Whether one (scalar or element) value is in range; NaN and ±inf never are."""
        if self.bits:
            return isinstance(v, int) and v >= 0 and v & ~self.mask == 0
        if self.exclusive:
            return any(v == k for k, _ in self.values)
        return bool(self.lo <= v <= self.hi) or any(v == k for k, _ in self.values)

    def problem(self, value: Any) -> str | None:
        """Why `value` cannot be encoded in this field, or None (the slow, exact check)."""
        t = self.type
        if t is TEXT:
            if not isinstance(value, str):
                return f"expected str, got {type(value).__name__}"
            try:
                n = len(value.encode("utf-8"))
            except UnicodeEncodeError as e:
                return f"not encodable as UTF-8 ({e.reason})"
            return None if n <= (self.count or 0) else f"{n} UTF-8 bytes, at most {self.count} allowed"
        if self.count is None:
            return self._element_problem(value, "")
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            return f"expected a sequence of {self.count} values, got {type(value).__name__}"
        if len(value) != self.count:
            return f"expected {self.count} values, got {len(value)}"
        for i, v in enumerate(value):
            p = self._element_problem(v, f"[{i}] = {v!r}: ")
            if p:
                return p
        return None

    def _element_problem(self, v: Any, where: str) -> str | None:
        if self.type.is_float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return f"{where}expected a number, got {type(v).__name__}"
        elif isinstance(v, bool) or not isinstance(v, int):
            return f"{where}expected an int, got {type(v).__name__}"
        if self.allows(v):
            return None
        if self.bits:
            return f"{where}bits {v & ~self.mask if v >= 0 else v:#x} outside the mask {self.mask:#x}"
        return f"{where}allowed: {self.range_text()}"

    def range_text(self) -> str:
        """The allowed values, as the docs show them."""
        t = self.type
        if t is TEXT:
            return f"<= {self.count} bytes"
        if self.bits:
            return f"mask {self.mask:#06x}"
        keys = [k for k, _ in self.values]
        if self.exclusive:
            if keys == list(range(keys[0], keys[-1] + 1)) and len(keys) > 2:
                return f"{keys[0]}..{keys[-1]}"
            return ", ".join(str(k) for k in keys)
        extra = "".join(f", {k}" for k in keys if not self.lo <= k <= self.hi)
        if t.is_float:
            if self.lo == -self.hi:
                return f"±{_num(self.hi)}"
            return f">= {_num(self.lo)}" if self.hi == t.hi else f"{_num(self.lo)}..{_num(self.hi)}"
        return f"{_num(self.lo)}..{_num(self.hi)}{extra}"

    def canonical(self) -> str:
        """This field's line of the schema-hash text: everything that changes its bytes or range."""
        allowed = ",".join(str(k) for k, _ in self.values) if self.exclusive else ""
        extra = ",".join(str(k) for k, _ in self.values if not self.exclusive)
        return (f"field {self.name} {self.type.name} count={self.count} unit={self.unit} "
                f"range={self.lo!r}..{self.hi!r} only={allowed} also={extra} mask={self.mask:#x}")


def _num(x: float) -> str:
    if x == F32_MAX:
        return "3.4e38"
    return str(int(x)) if float(x).is_integer() else repr(x)


def wire(type_: WireType, count: int | None = None, *, unit: str = "", doc: str = "",
         lo: float | None = None, hi: float | None = None, values: Mapping[int, str] | None = None,
         bits: Mapping[int, str] | None = None) -> dict[str, FieldSpec]:
    """Dataclass-field metadata describing a field on the wire.

    `values` names values for the docs; given alone they are the only ones allowed, given with
    `lo`/`hi` they are allowed besides the range (`joint` 0..23 or 255 = all). `bits` names the
    bits of a bitmask; any other bit is refused. For TEXT, `count` is the byte limit.
    """
    names = _names(values)
    exclusive = bool(names) and lo is None and hi is None
    spec = FieldSpec(
        name="", type=type_, count=count, unit=unit, doc=doc,
        lo=type_.lo if lo is None else lo, hi=type_.hi if hi is None else hi,
        values=names, exclusive=exclusive, bits=_names(bits),
    )
    return {WIRE_KEY: spec}


def named(spec: FieldSpec, name: str) -> FieldSpec:
    return replace(spec, name=name)


# --- compiled per-field codecs -----------------------------------------------------------
# Scalars go straight into the message's struct; the codec checks those that are `narrowed`.
# Arrays and text are packed to bytes first (`packer`) and unpacked from bytes (`unpacker`);
# those raise ValueError/TypeError/struct.error on a bad value, and the codec then asks
# `FieldSpec.problem` for the exact reason (the fast path stays free of error text).

Pack = Callable[[Any], bytes]
Unpack = Callable[[bytes], Any]

_LOW_NIBBLE = bytes(b & 0x0F for b in range(256))
_HIGH_NIBBLE = bytes(b >> 4 for b in range(256))
_SHIFT_LEFT_4 = bytes((b << 4) & 0xFF for b in range(256))
_NIBBLES = bytes(range(16))
_PERCENTS = bytes(range(101))
# High bytes of a big-endian half whose exponent is all ones (inf or NaN) are the ones left
# after deleting these: a non-finite check on packed bytes in one C call.
_FINITE_HALF_HIGH = bytes(b for b in range(256) if b & 0x7C != 0x7C)


def _finite_halves(packed: bytes) -> bool:
    return not packed[0::2].translate(None, _FINITE_HALF_HIGH)


def packer(spec: FieldSpec) -> Pack:
    """bytes of an array or text field (raises on any value it cannot carry)."""
    t, n = spec.type, spec.count or 0
    if t is TEXT:
        limit = n

        def pack_text(value: str) -> bytes:
            data = str.encode(value, "utf-8")
            if len(data) > limit:
                raise ValueError("text too long")
            return data
        return pack_text
    if t is U12:
        return _u12_packer(n)
    s = struct.Struct(f">{n}{t.code}")
    if t is PCT:
        def pack_percent(values: Any) -> bytes:
            data = s.pack(*values)  # struct checks the count, the type and 0..255
            if data.translate(None, _PERCENTS):
                raise ValueError("above 100")
            return data
        return pack_percent
    if t is F16:
        lo, hi = spec.lo, spec.hi

        def pack_halves(values: Any) -> bytes:
            data = s.pack(*values)  # struct refuses |x| >= 65520 but packs NaN and inf
            if not _finite_halves(data):
                raise ValueError("not finite")
            if not lo <= min(values) <= max(values) <= hi:  # exact now NaN is ruled out
                raise ValueError("out of range")
            return data
        return pack_halves
    if spec.narrowed:
        allows = spec.allows

        def pack_checked(values: Any) -> bytes:
            data = s.pack(*values)
            if not all(map(allows, values)):
                raise ValueError("out of range")
            return data
        return pack_checked
    return lambda values: s.pack(*values)


def _u12_packer(n: int) -> Pack:
    wide = struct.Struct(f">{n}H")
    half = n // 2

    def pack_u12(values: Any) -> bytes:
        data = wide.pack(*values)  # struct checks the count, the type and 0..65535
        high = data[0::2]
        if high.translate(None, _NIBBLES):  # a high byte above 0x0F is a value above 4095
            raise ValueError("above 4095")
        # first half's nibbles to bits 7..4, second half's to 3..0: one OR as big ints
        nibbles = (int.from_bytes(high[:half].translate(_SHIFT_LEFT_4), "big")
                   | int.from_bytes(high[half:], "big"))
        return data[1::2] + nibbles.to_bytes(half, "big")
    return pack_u12


def unpacker(spec: FieldSpec) -> Unpack:
    """The value of an array or text field from its bytes (ValueError with the reason)."""
    t, n = spec.type, spec.count or 0
    if t is TEXT:
        return lambda data: data.decode("utf-8")  # UnicodeDecodeError is a ValueError
    if t is U12:
        wide = struct.Struct(f">{n}H")
        size = 2 * n

        def unpack_u12(data: bytes) -> Any:
            out = bytearray(size)  # n big-endian u16: high nibble byte, then low byte
            nibbles = data[n:]
            out[0::2] = nibbles.translate(_HIGH_NIBBLE) + nibbles.translate(_LOW_NIBBLE)
            out[1::2] = data[:n]
            return wide.unpack(out)
        return unpack_u12
    if t is PCT:
        def unpack_percent(data: bytes) -> Any:
            if data.translate(None, _PERCENTS):
                raise ValueError(f"a value above 100: {max(data)}")
            return tuple(data)
        return unpack_percent
    s = struct.Struct(f">{n}{t.code}")
    if t is F16 and spec.lo == -F16_MAX and spec.hi == F16_MAX:
        def unpack_halves(data: bytes) -> Any:
            if not _finite_halves(data):
                raise ValueError("a half that is inf or NaN")
            return s.unpack(data)  # every finite half is within ±65504
        return unpack_halves
    if spec.narrowed:
        allows = spec.allows

        def unpack_checked(data: bytes) -> Any:
            values = s.unpack(data)
            if not all(map(allows, values)):
                bad = next(v for v in values if not allows(v))
                raise ValueError(f"{bad!r} outside {spec.range_text()}")
            return values
        return unpack_checked
    return s.unpack
