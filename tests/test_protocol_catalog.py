"""The message catalog: ids, sizes, ranges, the schema hash, every message round-tripped with
strategies derived from its own field specs, every field's refusals, and the generated docs."""

from __future__ import annotations

import dataclasses
import math
import pickle
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from config import load_config
from config.schema import LinkConfig
from protocol import catalog as cat
from protocol import docgen
from protocol.catalog import Direction, Kind, Message, MessageSpec
from protocol.codec import Frame, FrameDecoder, decode_frame, decode_message, encode, wire_size
from protocol.errors import (
    CatalogError,
    CrcError,
    EncodeError,
    FieldDecodeError,
    PayloadLengthError,
    ProtocolError,
)
from protocol.fields import F16, F32, PCT, TEXT, U8, U12, U32, FieldSpec, wire

ALL = [cat.MESSAGES[t] for t in sorted(cat.MESSAGES)]

# Stable ids and payload sizes: a change here is a change of the wire format.
IDS = {"HELLO": 1, "HEARTBEAT": 2, "TEXT": 3, "SENSOR_FRAME": 8, "LLC_STATUS": 9, "FOOT_FORCES": 16,
       "JOINT_SETPOINTS": 17, "DUTY_CYCLES": 18, "ENABLE": 24, "GAINS": 25, "PARAM_SET": 26, "PARAM_GET": 27,
       "ESTOP": 28, "TXN_RESULT": 32, "PARAM_VALUE": 33}
PAYLOADS = {"HELLO": 24, "HEARTBEAT": 5, "TEXT": 1, "SENSOR_FRAME": 70, "LLC_STATUS": 45,
            "FOOT_FORCES": 36, "JOINT_SETPOINTS": 36, "DUTY_CYCLES": 48, "ENABLE": 6, "GAINS": 12,
            "PARAM_SET": 7, "PARAM_GET": 3, "ESTOP": 2, "TXN_RESULT": 2, "PARAM_VALUE": 8}
PINNED_SCHEMA_HASH = 0x67a1b684  # protocol version 3: the sensor frame at 44 channels (the gyro)


# --- strategies from the field specs ------------------------------------------------------------

def element(f: FieldSpec) -> st.SearchStrategy[Any]:
    if f.bits:
        return st.sets(st.sampled_from([b for b, _ in f.bits])).map(lambda bits: sum(1 << b for b in bits))
    if f.exclusive:
        return st.sampled_from([k for k, _ in f.values])
    if f.type.is_float:
        return st.floats(min_value=f.lo, max_value=f.hi, width=16 if f.type is F16 else 32)
    ints = st.integers(int(f.lo), int(f.hi))
    return st.one_of(ints, st.sampled_from([k for k, _ in f.values])) if f.values else ints


def value(f: FieldSpec) -> st.SearchStrategy[Any]:
    if f.type is TEXT:
        return st.text(max_size=60).filter(lambda s: len(s.encode("utf-8")) <= (f.count or 0))
    if f.count is None:
        return element(f)
    return st.lists(element(f), min_size=f.count, max_size=f.count).map(tuple)


def messages(cls: type[Message]) -> st.SearchStrategy[Any]:
    spec = cat.message_spec(cls)
    return st.builds(cls, **{f.name: value(f) for f in spec.fields})


def example(cls: type[Message]) -> Any:
    """One valid message: every field at the low end of its range."""
    def low(f: FieldSpec) -> Any:
        if f.type is TEXT:
            return "ok"
        v: Any = 0 if f.bits else (f.values[0][0] if f.exclusive else (0.0 if f.type.is_float else int(f.lo)))
        return v if f.count is None else (v,) * f.count
    return cls(**{f.name: low(f) for f in cat.message_spec(cls).fields})


# --- the catalog ----------------------------------------------------------------------------------

def test_ids_names_and_sizes_are_stable() -> None:
    assert {c.NAME: c.TYPE_ID for c in ALL} == IDS
    assert {cat.message_spec(c).name: cat.message_spec(c).fixed_size for c in ALL} == PAYLOADS
    assert cat.SCHEMA_HASH == PINNED_SCHEMA_HASH, (
        f"the catalog changed (schema hash {cat.SCHEMA_HASH:#010x}): old builds will refuse this one's "
        "frames. If that is intended, update PINNED_SCHEMA_HASH and regenerate docs/PROTOCOL.md.")


def test_registry_and_class_attributes_agree() -> None:
    assert set(cat.MESSAGES_BY_NAME) == set(IDS)
    for cls in ALL:
        spec = cat.message_spec(cls)
        assert cat.MESSAGES[cls.TYPE_ID] is cls is cat.MESSAGES_BY_NAME[cls.NAME]
        assert (spec.type_id, spec.name, spec.kind, spec.direction) == (cls.TYPE_ID, cls.NAME, cls.KIND,
                                                                         cls.DIRECTION)
        assert 1 <= cls.TYPE_ID <= cat.MAX_TYPE_ID
        assert spec.max_payload <= cat.MAX_PAYLOAD
        assert [f.name for f in spec.fields] == [f.name for f in dataclasses.fields(cls)]
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(example(cls), spec.fields[0].name, 1)


def test_ids_are_grouped_by_role_as_documented() -> None:
    groups = {0: (Direction.BOTH, None), 1: (Direction.UP, Kind.STREAM), 2: (Direction.DOWN, Kind.STATE),
              3: (Direction.DOWN, Kind.TRANSACTION), 4: (Direction.UP, Kind.REPLY)}
    for cls in ALL:
        expected = groups[cls.TYPE_ID // 8]  # ids 1-7, 8-15, 16-23, 24-31, 32-39
        assert expected[0] == cls.DIRECTION and (expected[1] is None or expected[1] == cls.KIND), cls.NAME
        assert cls.DIRECTION in ("up", "down", "both")  # plain strings compare equal (StrEnum)


def test_transactions_and_replies_carry_a_txn_first() -> None:
    for cls in ALL:
        if cls.KIND in (Kind.TRANSACTION, Kind.REPLY):
            first = cat.message_spec(cls).fields[0]
            assert (first.name, first.type) == ("txn", U8)


def test_catalog_counts_are_the_default_robots() -> None:
    cfg = load_config()
    assert cfg.robot.adc.channels == cat.ROBOT3_CHANNELS and cfg.robot.adc.bits == 12
    # the frame's room past Robot 3's: the gyro's input and a spare (robot.gyro, issue 23)
    assert cat.CHANNELS == cat.ROBOT3_CHANNELS + 2 and load_config().robot.gyro.channel < cat.CHANNELS
    assert cfg.robot.valves == cat.VALVES
    assert len(cfg.robot.joints) == cat.JOINTS
    assert len(cfg.robot.legs) == cat.FEET
    assert (LinkConfig().baud, cfg.llc.pwm_hz) == (docgen.BAUD, docgen.PWM_HZ)
    assert LinkConfig().status_periods == docgen.STATUS_PERIODS
    assert LinkConfig().credit_window <= 15  # fits the header's credit nibble


def test_schema_hash_covers_the_wire_and_not_the_docs() -> None:
    specs = cat.specs()
    text = cat.canonical_text(specs)
    assert cat.schema_hash(text) == cat.SCHEMA_HASH

    def changed(**kw: Any) -> int:
        sensor = specs[[s.name for s in specs].index("SENSOR_FRAME")]
        fields = (dataclasses.replace(sensor.fields[0], **kw), *sensor.fields[1:])
        other = [dataclasses.replace(sensor, fields=fields) if s is sensor else s for s in specs]
        return cat.schema_hash(cat.canonical_text(other))

    assert changed(doc="reworded") == cat.SCHEMA_HASH
    for kw in ({"name": "first_tick"}, {"type": U8}, {"hi": 1000}, {"unit": "tick"},
               {"count": 2}):
        assert changed(**kw) != cat.SCHEMA_HASH, kw
    moved = [dataclasses.replace(s, type_id=s.type_id + 40) if s.name == "TEXT" else s for s in specs]
    assert cat.schema_hash(cat.canonical_text(moved)) != cat.SCHEMA_HASH


# --- round trips ----------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.NAME)
@given(data=st.data())
def test_every_message_round_trips(cls: type[Message], data: st.DataObject) -> None:
    msg = data.draw(messages(cls))
    seq, credit, ack = data.draw(st.tuples(st.integers(0, 255), st.integers(0, 15), st.integers(0, 15)))
    wire_bytes = encode(msg, seq, credit, ack)
    assert len(wire_bytes) == wire_size(msg) <= cat.MAX_PAYLOAD + 7
    assert 0 not in wire_bytes[:-1] and wire_bytes[-1] == 0
    frame = decode_frame(wire_bytes)
    assert (frame.type_id, frame.seq, frame.credit, frame.ack) == (cls.TYPE_ID, seq, credit, ack)
    assert decode_message(frame) == msg
    assert FrameDecoder().feed_messages(wire_bytes) == [(frame, msg)]


def test_text_is_limited_in_utf8_bytes() -> None:
    assert decode_message(decode_frame(encode(cat.Text(severity=1, text="é" * 99 + "x"), 0))) == \
        cat.Text(severity=1, text="é" * 99 + "x")
    for bad in ("x" * 200, "é" * 100, "\ud800", 5):
        with pytest.raises(EncodeError) as e:
            encode(cat.Text(severity=1, text=bad), 0)  # type: ignore[arg-type]
        assert (e.value.message_name, e.value.field) == ("TEXT", "text")
    with pytest.raises(FieldDecodeError) as d:
        decode_message(Frame(3, 0, 0, 0, b"\x01\xff\xfe"))
    assert d.value.field == "text"


# --- refusals, field by field ---------------------------------------------------------------------

def bad_values(f: FieldSpec) -> list[Any]:
    """Values the field must refuse (scalar or element level, then wrapped for arrays)."""
    if f.type is TEXT:
        return ["x" * ((f.count or 0) + 1), b"bytes"]
    if f.bits:
        elems: list[Any] = [1 << 15, -1]
    elif f.exclusive:
        elems = [max(k for k, _ in f.values) + 1, 1.5]
    elif f.type.is_float:
        elems = [math.nan, math.inf, -math.inf, f.hi * 2 if f.hi > 0 else 1e39, "1"]
        if f.lo == 0:
            elems.append(-1.0)
    else:
        elems = [int(f.hi) + 1, int(f.lo) - 1, 1.0, None]
        elems = [e for e in elems if not (isinstance(e, int) and any(e == k for k, _ in f.values))]
    if f.count is None:
        return elems
    n = f.count
    return [tuple([0] * (n - 1) + [e]) for e in elems] + [(0,) * (n - 1), (0,) * (n + 1), 5]


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.NAME)
def test_every_field_refuses_bad_values_naming_itself(cls: type[Message]) -> None:
    spec = cat.message_spec(cls)
    good = example(cls)
    encode(good, 0)
    for f in spec.fields:
        for bad in bad_values(f):
            msg = dataclasses.replace(good, **{f.name: bad})
            with pytest.raises(EncodeError) as e:
                encode(msg, 0)
            assert (e.value.message_name, e.value.field) == (spec.name, f.name), bad
            assert e.value.value is bad and e.value.reason


def test_specific_limits() -> None:
    with pytest.raises(EncodeError, match="4095"):
        encode(cat.JointSetpoints(position=(4096,) + (0,) * 23), 0)
    with pytest.raises(EncodeError, match="joint_mask"):
        encode(cat.Enable(txn=1, joint_mask=1 << cat.JOINTS, mode=cat.MODE_POSITION), 0)
    encode(cat.Enable(txn=1, joint_mask=cat.JOINT_MASK_ALL, mode=cat.MODE_POSITION_FF), 0)
    with pytest.raises(EncodeError, match="mode"):
        encode(cat.Enable(txn=1, joint_mask=1, mode=4), 0)
    with pytest.raises(EncodeError, match="duty"):
        encode(cat.DutyCycles(duty=(101,) + (0,) * 47), 0)
    encode(cat.Gains(txn=0, joint=cat.JOINT_ALL, stiffness=0.0, damping=0.0, feedforward=0.0), 0)
    with pytest.raises(EncodeError, match="joint"):
        encode(cat.Gains(txn=0, joint=cat.JOINTS, stiffness=0.0, damping=0.0, feedforward=0.0), 0)


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.NAME)
def test_payloads_of_the_wrong_size_are_refused(cls: type[Message]) -> None:
    spec = cat.message_spec(cls)
    payload = decode_frame(encode(example(cls), 0)).payload
    sizes = [spec.fixed_size - 1] if spec.text else [len(payload) - 1, len(payload) + 1]
    for n in (s for s in sizes if s >= 0):
        with pytest.raises(PayloadLengthError) as e:
            decode_message(Frame(cls.TYPE_ID, 0, 0, 0, (payload + bytes(1))[:n]))
        assert (e.value.message_name, e.value.actual) == (spec.name, n)
        assert e.value.expected == (spec.fixed_size if not spec.text else spec.min_payload)


@pytest.mark.parametrize(("cls", "offset", "byte", "field"), [
    (cat.DutyCycles, 7, 101, "duty"),
    (cat.Enable, 5, 4, "mode"),
    (cat.Enable, 1, 0x01, "joint_mask"),  # bit 24 set
    (cat.Heartbeat, 4, 5, "state"),
    (cat.LlcStatus, 42, 0x80, "faults"),
    (cat.LlcStatus, 16, 0xBC, "late_p99_us"),  # -1.0 as a half
    (cat.Gains, 1, 24, "joint"),
    (cat.Gains, 2, 0xFF, "stiffness"),  # -1.7e38: negative
    (cat.Hello, 9, 2, "role"),
    (cat.Hello, 23, 16, "credit_window"),
    (cat.TxnResult, 1, 99, "status"),
    (cat.Text, 0, 9, "severity"),
])
def test_decoded_values_out_of_range_are_refused(cls: type[Message], offset: int, byte: int,
                                                 field: str) -> None:
    payload = bytearray(decode_frame(encode(example(cls), 0)).payload)
    payload[offset] = byte
    with pytest.raises(FieldDecodeError) as e:
        decode_message(Frame(cls.TYPE_ID, 0, 0, 0, bytes(payload)))
    assert (e.value.message_name, e.value.field) == (cat.message_spec(cls).name, field)


# --- the catalog refuses malformed messages ---------------------------------------------------------

def spec_of(cls: type, type_id: int = 60) -> MessageSpec:
    return cat.build_spec(cls, type_id, "TEST", Kind.STREAM, Direction.UP)


def test_malformed_message_classes_are_catalog_errors() -> None:
    @dataclasses.dataclass(frozen=True)
    class Fine(Message):
        a: int = dataclasses.field(metadata=wire(U8))
    spec_of(Fine)
    for type_id in (0, 64):
        with pytest.raises(CatalogError, match="type id"):
            spec_of(Fine, type_id)

    @dataclasses.dataclass
    class Mutable(Message):
        a: int = dataclasses.field(metadata=wire(U8))

    @dataclasses.dataclass(frozen=True)
    class NoWire(Message):
        a: int = 0

    @dataclasses.dataclass(frozen=True)
    class TextFirst(Message):
        t: str = dataclasses.field(metadata=wire(TEXT, 10))
        a: int = dataclasses.field(metadata=wire(U8))

    @dataclasses.dataclass(frozen=True)
    class OddU12(Message):
        a: tuple[int, ...] = dataclasses.field(metadata=wire(U12, 3))

    @dataclasses.dataclass(frozen=True)
    class TooBig(Message):
        a: tuple[int, ...] = dataclasses.field(metadata=wire(U32, 51))

    for bad, reason in ((Mutable, "frozen"), (NoWire, "wire"), (TextFirst, "last"), (OddU12, "even"),
                        (TooBig, "payload")):
        with pytest.raises(CatalogError, match=reason):
            spec_of(bad)
    with pytest.raises(CatalogError, match="taken"):
        cat.message(cat.SensorFrame.TYPE_ID, "ANOTHER", Kind.STREAM, Direction.UP)(Fine)
    with pytest.raises(CatalogError, match="not a catalog message"):
        cat.message_spec(Fine)


def test_field_specs_describe_their_ranges() -> None:
    duty = cat.message_spec(cat.DutyCycles).fields[0]
    assert (duty.type, duty.count, duty.range_text(), duty.size) == (PCT, cat.VALVES, "0..100", 48)
    joint = cat.message_spec(cat.Gains).fields[1]
    assert joint.range_text() == "0..23, 255" and joint.allows(255) and not joint.allows(24)
    p99 = cat.message_spec(cat.LlcStatus).fields[3]
    assert p99.type is F16 and p99.range_text() == ">= 0" and not p99.allows(math.nan)
    value_field = cat.message_spec(cat.ParamSet).fields[2]
    assert value_field.type is F32 and not value_field.allows(math.inf)


def test_errors_carry_their_values_and_pickle() -> None:
    for err in (CrcError(0x1234, 0x4321), PayloadLengthError("TEXT", 1, 0, "at least"),
                EncodeError("GAINS", "joint", 30, "allowed: 0..23, 255"),
                FieldDecodeError("DUTY_CYCLES", "duty", 101, "above 100")):
        copy = pickle.loads(pickle.dumps(err))
        assert type(copy) is type(err) and str(copy) == str(err) and vars(copy) == vars(err)
        assert isinstance(copy, ProtocolError)
    assert "0x1234" in str(CrcError(0x1234, 0x4321))


# --- the generated docs -------------------------------------------------------------------------------

def test_protocol_md_is_rendered_from_the_catalog() -> None:
    committed = (Path(__file__).resolve().parents[1] / "docs" / "PROTOCOL.md").read_text(encoding="utf-8")
    assert committed == docgen.render(), "stale: run python -m protocol.docgen > docs/PROTOCOL.md"


def test_docs_name_every_message_and_the_budget() -> None:
    text = docgen.render()
    for cls in ALL:
        assert f"### {cls.NAME}" in text
    assert f"{cat.SCHEMA_HASH:#010x}" in text and "## Link behaviour (session layer)" in text
    rows = docgen.posture_budget()
    per = docgen.bytes_per_period()
    assert round(docgen.byte_time_us(), 1) == 86.8 and per == 144
    for direction in ("up", "down"):
        assert sum(r.bytes_per_period for r in rows if r.direction == direction) <= 0.6 * per
