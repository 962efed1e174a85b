"""The generated CDR encoder (mcaplog.cdr._compile) writes the bytes the op-per-field encoder
it replaced wrote, kept here as the reference, and refuses what it refused."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaplog import topics as T
from mcaplog.cdr import ENCAPSULATION, PRIMITIVES, CdrCodec, Field, MessageDef
from mcaplog.errors import SchemaError

# ---- the reference: mcaplog.cdr's encoder before the generated one (e915cb5), as it was ----------
Op = Callable[[bytearray, Sequence[Any]], None]
_COUNT = struct.Struct("<I")
REFUSED = (struct.error, TypeError, OverflowError, UnicodeEncodeError)


def _pad(offset: int, align: int) -> int:
    return (-offset) % align


def reference_ops(fields: Sequence[Field]) -> list[Op]:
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


def _sequence_op(i: int, code: str, size: int) -> Op:
    raw_bytes = code == "B"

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


def reference_encode(msg: MessageDef, vals: Sequence[Any]) -> bytes:
    out = bytearray(ENCAPSULATION)
    for op in reference_ops(msg.fields):
        op(out, vals)
    return bytes(out)


# ---- messages and values -----------------------------------------------------------------------
RANGES = {"int8": (-128, 127), "uint8": (0, 255), "int16": (-2**15, 2**15 - 1), "uint16": (0, 2**16 - 1),
          "int32": (-2**31, 2**31 - 1), "uint32": (0, 2**32 - 1), "int64": (-2**63, 2**63 - 1),
          "uint64": (0, 2**64 - 1)}


def element(type_: str) -> st.SearchStrategy[Any]:
    if type_ == "string":
        return st.text(max_size=9)
    if type_ == "bool":
        return st.booleans()
    if type_ == "float64":
        return st.floats()  # NaN and the infinities too
    if type_ == "float32":
        return st.floats(width=32)
    lo, hi = RANGES[type_]
    return st.integers(lo, hi)


def valid(f: Field) -> st.SearchStrategy[Any]:
    one = element(f.type)
    if f.length is None:
        return one
    if f.length == 0:
        items = st.lists(one, max_size=9)
        if f.type == "uint8":  # a link frame's raw bytes
            return items | st.binary(max_size=9) | st.binary(max_size=9).map(bytearray)
        return items | items.map(tuple)
    return st.lists(one, min_size=f.length, max_size=f.length).map(tuple)


# any type at any offset: scalars after sequences and strings, 8-byte arrays at odd offsets
any_field = st.tuples(st.sampled_from([*PRIMITIVES, "string"]),
                      st.sampled_from([None, None, 0, 0, 1, 2, 3, 5]))


@st.composite
def messages(draw: st.DrawFn, bad: bool = False) -> tuple[MessageDef, list[Any]]:
    kinds = draw(st.lists(any_field.filter(lambda k: not (k[0] == "string" and k[1] is not None)),
                          min_size=1, max_size=10))
    msg = MessageDef("test/Random", tuple(Field(f"f{i}", t, n) for i, (t, n) in enumerate(kinds)))
    wrong = (st.none() | st.integers() | st.floats() | st.text(max_size=3)
             | st.lists(st.integers() | st.floats(), max_size=4))
    vals = [draw(wrong if bad and draw(st.integers(0, 4)) == 0 else valid(f)) for f in msg.fields]
    return msg, vals


@settings(max_examples=400, deadline=None)
@given(messages())
def test_the_generated_encoder_writes_the_reference_bytes(case: tuple[MessageDef, list[Any]]) -> None:
    msg, vals = case
    codec = CdrCodec(msg)
    expected = reference_encode(msg, vals)
    assert codec.encode(vals) == expected, codec.source
    assert codec.encode(tuple(vals)) == expected
    assert codec.encode(dict(zip(codec.names, vals, strict=True))) == expected


@settings(max_examples=400, deadline=None)
@given(messages(bad=True))
def test_the_generated_encoder_refuses_what_the_reference_refused(case: tuple[MessageDef, list[Any]]) -> None:
    msg, vals = case
    try:
        expected: bytes | None = reference_encode(msg, vals)
    except REFUSED:
        expected = None
    if expected is None:
        with pytest.raises(SchemaError, match="cannot encode"):
            CdrCodec(msg).encode(vals)
    else:
        assert CdrCodec(msg).encode(vals) == expected


@pytest.mark.parametrize("topic", [t for t in T.TOPICS if t.message_encoding == "cdr"], ids=lambda t: t.name)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_every_catalog_message_encodes_as_the_reference(topic: T.Topic, data: st.DataObject) -> None:
    msg = topic.message
    assert msg is not None
    vals = [data.draw(valid(f)) for f in msg.fields]
    assert T.codec(topic).encode(vals) == reference_encode(msg, vals)


def test_eight_byte_elements_after_an_unknown_offset_are_padded_at_run_time() -> None:
    msg = MessageDef("test/Odd", (Field("s", "string"), Field("d", "float64", 0), Field("b", "uint8"),
                                  Field("q", "uint64", 2), Field("e", "float64", 0)))
    codec = CdrCodec(msg)
    for text in ("", "a", "ab", "abc", "abcd"):
        for d in ([], [1.5], [math.nan, -math.inf]):
            vals = [text, d, 7, (1, 2**64 - 1), d]
            assert codec.encode(vals) == reference_encode(msg, vals)
            assert codec.decode(codec.encode(vals))["q"] == [1, 2**64 - 1]


def test_a_message_without_fields_is_its_header() -> None:
    assert CdrCodec(MessageDef("test/Empty", ())).encode(()) == ENCAPSULATION
