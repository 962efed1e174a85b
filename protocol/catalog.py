"""The message catalog: every message on the HLC<->LLC link, written once.

Each message is a frozen dataclass; each field's metadata (`fields.wire`) says what it is on
the wire. The codec (codec.py) compiles its encoders and decoders from these classes, the
docs (docs/PROTOCOL.md, by docgen.py) are rendered from them, and SCHEMA_HASH is the hash of
their canonical text: change a message and the hash changes, so an old build's frames fail
the new build's CRC instead of being misread.

Type ids are stable: never reuse or renumber one; add new messages at free ids. The ids are
grouped by role: 1-7 link management (both directions), 8-15 LLC streams (up), 16-23
latest-value state (down), 24-31 transactions (down), 32-39 replies (up). 0 is never
assigned, so an all-zero header is always an unknown type.

    frame = codec.encode(SensorFrame(tick=k, counts=counts), seq=s, credit=c, ack=a)
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import ClassVar, TypeVar

from protocol.errors import CatalogError
from protocol.fields import F16, F32, PCT, TEXT, U8, U12, U16, U32, U64, WIRE_KEY, FieldSpec, named, wire

# the header's 2-bit version field, in the schema hash; 2: the sensor reference; 3: the sensor
# frame's two channels beyond Robot 3's 42 (the rate gyro's, issue 23)
PROTOCOL_VERSION = 3
MAX_PAYLOAD = 200  # bytes; keeps a frame body <= 205 so COBS adds exactly one byte
HEADER_SIZE = 3
CRC_SIZE = 2
MAX_TYPE_ID = 63  # 6 bits in the header

# The default robot (config/robot3.toml); a robot with other counts needs another catalog,
# and HELLO carries the counts so two sides that disagree refuse each other.
# Analog channels in a sensor frame: 24 joint pots + 18 strain gages, then room for two more
# inputs of the ADC (channel 42: the rate gyro, `robot.gyro`; 43 spare). A u12 array is even in
# length, so two; a robot with fewer channels (robot.adc.channels) sends zeros past its last.
ROBOT3_CHANNELS = 42
CHANNELS = 44
VALVES = 48  # two per joint (extensor, flexor)
JOINTS = 24
FEET = 6


class Kind(StrEnum):
    STATE = "state"  # latest value wins; never queued behind an older one
    TRANSACTION = "transaction"  # sequenced, acknowledged, retransmitted on loss
    REPLY = "reply"  # the answer to a transaction
    STREAM = "stream"  # sent periodically; a lost one is superseded by the next


class Direction(StrEnum):
    UP = "up"  # LLC -> HLC
    DOWN = "down"  # HLC -> LLC
    BOTH = "both"


# Named values. Module constants (not enums) so the session layer compares plain ints.
ROLE_LLC, ROLE_HLC = 0, 1
ROLES = {ROLE_LLC: "LLC", ROLE_HLC: "HLC"}

STATE_BOOTING, STATE_WAITING, STATE_RUNNING, STATE_LINK_LOST, STATE_SAFE = range(5)
STATES = {STATE_BOOTING: "booting", STATE_WAITING: "waiting for the handshake",
          STATE_RUNNING: "running (in a session)", STATE_LINK_LOST: "link lost (watchdog or silence)",
          STATE_SAFE: "safe: valves de-energized (fault or e-stop)"}

MODE_DISABLED, MODE_OPEN_LOOP, MODE_POSITION, MODE_POSITION_FF = range(4)
MODES = {MODE_DISABLED: "disabled (valves closed)", MODE_OPEN_LOOP: "open-loop duty (DUTY_CYCLES)",
         MODE_POSITION: "position (JOINT_SETPOINTS)", MODE_POSITION_FF: "position + feed-forward"}

(STATUS_OK, STATUS_UNKNOWN_PARAM, STATUS_OUT_OF_RANGE, STATUS_BAD_STATE, STATUS_READ_ONLY,
 STATUS_UNKNOWN_JOINT, STATUS_BUSY, STATUS_FAULT, STATUS_UNSUPPORTED, STATUS_ESTOPPED) = range(10)
STATUSES = {
    STATUS_OK: "ok", STATUS_UNKNOWN_PARAM: "unknown param id", STATUS_OUT_OF_RANGE: "value out of range",
    STATUS_BAD_STATE: "not allowed in the current state", STATUS_READ_ONLY: "param is read-only",
    STATUS_UNKNOWN_JOINT: "no such joint", STATUS_BUSY: "busy, send again later",
    STATUS_FAULT: "failed: LLC fault", STATUS_UNSUPPORTED: "not supported by this LLC",
    STATUS_ESTOPPED: "refused: emergency stop engaged (ESTOP release first)",
}

ESTOP_RELEASE, ESTOP_ENGAGE = 0, 1
ESTOP_ACTIONS = {ESTOP_RELEASE: "release (re-arm; every joint stays disabled until ENABLE)",
                 ESTOP_ENGAGE: "engage (every valve de-energized, latched)"}

SEVERITY_DEBUG, SEVERITY_INFO, SEVERITY_WARNING, SEVERITY_ERROR, SEVERITY_FAULT = range(5)
SEVERITIES = {SEVERITY_DEBUG: "debug", SEVERITY_INFO: "info", SEVERITY_WARNING: "warning",
              SEVERITY_ERROR: "error", SEVERITY_FAULT: "fault"}

FAULT_OVERRUN, FAULT_WATCHDOG, FAULT_HAL, FAULT_SENSOR_RANGE = 1 << 0, 1 << 1, 1 << 2, 1 << 3
FAULT_HANDSHAKE, FAULT_ESTOP, FAULT_TX_OVERFLOW, FAULT_CREDIT = 1 << 4, 1 << 5, 1 << 6, 1 << 7
FAULT_BITS = {0: "tick overrun", 1: "link watchdog fired", 2: "HAL fault (valves made safe)",
              3: "sensor reading out of range", 4: "HELLO refused", 5: "emergency stop",
              6: "transmit queue dropped frames", 7: "peer sent beyond its credit"}

JOINT_ALL = 0xFF
JOINT_MASK_ALL = (1 << JOINTS) - 1


class Message:
    """Base of every catalog message; `message()` fills in the class attributes."""

    __slots__ = ()
    TYPE_ID: ClassVar[int]
    NAME: ClassVar[str]
    KIND: ClassVar[Kind]
    DIRECTION: ClassVar[Direction]


@dataclass(frozen=True)
class MessageSpec:
    """One message as the codec and the docs see it."""

    type_id: int
    name: str
    cls: type[Message]
    kind: Kind
    direction: Direction
    doc: str
    fields: tuple[FieldSpec, ...]
    fixed_size: int  # bytes of every field but trailing text
    text: FieldSpec | None  # the trailing text field, if any

    @property
    def min_payload(self) -> int:
        return self.fixed_size

    @property
    def max_payload(self) -> int:
        return self.fixed_size + (self.text.count or 0 if self.text else 0)

    @property
    def fixed_wire_size(self) -> int | None:
        """Wire bytes of every frame of this type, or None if they vary (trailing text)."""
        return None if self.text else wire_overhead() + self.fixed_size


def wire_overhead() -> int:
    """Wire bytes a frame adds to its payload: header, CRC, the COBS code byte, the delimiter."""
    return HEADER_SIZE + CRC_SIZE + 1 + 1


MESSAGES: dict[int, type[Message]] = {}
MESSAGES_BY_NAME: dict[str, type[Message]] = {}
_SPECS: dict[type[Message], MessageSpec] = {}
_M = TypeVar("_M", bound=Message)


def build_spec(cls: type[Message], type_id: int, name: str, kind: Kind, direction: Direction) -> MessageSpec:
    """The spec of a message class; CatalogError if the class cannot be a catalog message."""
    if not 1 <= type_id <= MAX_TYPE_ID:
        raise CatalogError(name, f"type id {type_id} outside 1..{MAX_TYPE_ID}")
    if not dataclasses.is_dataclass(cls) or not cls.__dataclass_params__.frozen:
        raise CatalogError(name, "must be a frozen dataclass")
    specs: list[FieldSpec] = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(WIRE_KEY)
        if not isinstance(spec, FieldSpec):
            raise CatalogError(name, f"field {f.name} has no wire() metadata")
        spec = named(spec, f.name)
        if specs and specs[-1].type is TEXT:
            raise CatalogError(name, f"field {f.name} follows the text field (text must be last)")
        if spec.type is U12 and (spec.count is None or spec.count % 2):
            raise CatalogError(name, f"u12 field {f.name} needs an even count, got {spec.count}")
        if spec.count is not None and spec.count < 1:
            raise CatalogError(name, f"field {f.name} has count {spec.count}")
        specs.append(spec)
    text = specs[-1] if specs and specs[-1].type is TEXT else None
    fixed = sum(s.size for s in specs)
    doc = (cls.__doc__ or "").strip()
    out = MessageSpec(type_id, name, cls, kind, direction, doc, tuple(specs), fixed, text)
    if out.max_payload > MAX_PAYLOAD:
        raise CatalogError(name, f"payload up to {out.max_payload} bytes, at most {MAX_PAYLOAD} allowed")
    return out


def message(type_id: int, name: str, kind: Kind, direction: Direction) -> Callable[[type[_M]], type[_M]]:
    """Class decorator: make a frozen dataclass a catalog message under `type_id` and `name`."""

    def register(cls: type[_M]) -> type[_M]:
        spec = build_spec(cls, type_id, name, kind, direction)
        if type_id in MESSAGES:
            raise CatalogError(name, f"type id {type_id} already taken by {MESSAGES[type_id].NAME}")
        if name in MESSAGES_BY_NAME:
            raise CatalogError(name, "name already taken")
        cls.TYPE_ID, cls.NAME, cls.KIND, cls.DIRECTION = type_id, name, kind, direction
        MESSAGES[type_id] = MESSAGES_BY_NAME[name] = cls
        _SPECS[cls] = spec
        return cls
    return register


def message_spec(cls: type[Message] | Message) -> MessageSpec:
    """The spec of a catalog message class (or of a message's class)."""
    key = cls if isinstance(cls, type) else type(cls)
    try:
        return _SPECS[key]
    except KeyError:
        raise CatalogError(getattr(key, "__name__", repr(key)), "not a catalog message") from None


def specs() -> list[MessageSpec]:
    """Every message spec, by type id."""
    return [_SPECS[MESSAGES[t]] for t in sorted(MESSAGES)]


# --- the messages ------------------------------------------------------------------------

@message(1, "HELLO", Kind.STREAM, Direction.BOTH)
@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Opens a session. The HLC repeats it until the LLC answers with its own; each side refuses
    a peer whose version, schema hash, config hash or counts differ from its own."""

    protocol_version: int = field(metadata=wire(U8, doc="PROTOCOL_VERSION of the sender"))
    schema_hash: int = field(metadata=wire(U32, doc="SCHEMA_HASH of the sender's catalog"))
    config_hash: int = field(metadata=wire(U32, doc="hash of the robot config (joint table, slots)"))
    role: int = field(metadata=wire(U8, values=ROLES, doc="who sends it"))
    session_id: int = field(metadata=wire(U32, doc="random per start of the sender, so a restart is seen"))
    channels: int = field(metadata=wire(U8, doc="analog channels in a sensor frame"))
    valves: int = field(metadata=wire(U8, doc="valves (entries of DUTY_CYCLES)"))
    joints: int = field(metadata=wire(U8, doc="joints (entries of JOINT_SETPOINTS)"))
    tick_hz: int = field(metadata=wire(U32, unit="Hz", doc="LLC scheduler tick rate"))
    pwm_hz: int = field(metadata=wire(U8, unit="Hz", doc="PWM rate: one sensor frame per PWM period"))
    max_payload: int = field(metadata=wire(U8, unit="B", doc="largest payload the sender accepts"))
    credit_window: int = field(metadata=wire(U8, hi=15, doc="command frames the LLC buffers per period"))


@message(2, "HEARTBEAT", Kind.STREAM, Direction.BOTH)
@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    """Keeps a quiet direction alive and says the sender's state (the HLC sends one in any period
    it has nothing else to send; an LLC without a session sends one every few periods)."""

    period: int = field(metadata=wire(U32, doc="sender's PWM period counter, mod 2^32"))
    state: int = field(metadata=wire(U8, values=STATES, doc="sender's state"))


@message(3, "TEXT", Kind.STREAM, Direction.BOTH)
@dataclass(frozen=True, slots=True)
class Text(Message):
    """A log line or a fault report (why a HELLO was refused, what faulted)."""

    severity: int = field(metadata=wire(U8, values=SEVERITIES))
    text: str = field(metadata=wire(TEXT, MAX_PAYLOAD - 1, doc="UTF-8, the rest of the payload"))


@message(8, "SENSOR_FRAME", Kind.STREAM, Direction.UP)
@dataclass(frozen=True, slots=True)
class SensorFrame(Message):
    """One PWM period's samples: every analog channel's latest 12-bit reading, sent as soon as
    the period's last channel is sampled. The header's credit field carries the LLC's credit."""

    tick: int = field(metadata=wire(U32, doc="first scheduler tick of the frame, mod 2^32"))
    counts: tuple[int, ...] = field(metadata=wire(U12, CHANNELS, unit="count",
                                                  doc="ADC counts by channel; 0 past robot.adc.channels"))


@message(9, "LLC_STATUS", Kind.STREAM, Direction.UP)
@dataclass(frozen=True, slots=True)
class LlcStatus(Message):
    """The LLC's health and link counters (every `link.status_periods`). Counters are totals
    since the LLC started, wrapping at their width."""

    tick: int = field(metadata=wire(U64, doc="scheduler tick now"))
    overruns: int = field(metadata=wire(U32, doc="ticks started more than one tick late"))
    late_max_us: int = field(metadata=wire(U32, unit="µs", doc="worst tick lateness"))
    late_p99_us: float = field(metadata=wire(F16, unit="µs", lo=0.0, doc="99th percentile of tick lateness"))
    frames_good: int = field(metadata=wire(U32, doc="command frames received intact"))
    crc_failures: int = field(metadata=wire(U32, doc="frames refused by the CRC"))
    bytes_discarded: int = field(metadata=wire(U32, unit="B", doc="bytes lost hunting or in bad frames"))
    seq_gaps: int = field(metadata=wire(U32, doc="command frames lost (sequence jumps)"))
    credit_stalls: int = field(metadata=wire(U32, doc="command frames beyond the advertised credit"))
    retransmissions: int = field(metadata=wire(U32, doc="transactions received again (already executed)"))
    faults: int = field(metadata=wire(U16, bits=FAULT_BITS, doc="faults active now, bitmask"))
    state: int = field(metadata=wire(U8, values=STATES))


@message(16, "FOOT_FORCES", Kind.STATE, Direction.DOWN)
@dataclass(frozen=True, slots=True)
class FootForces(Message):
    """Desired ground-reaction force of each foot (posture control), in the body frame."""

    force: tuple[float, ...] = field(metadata=wire(F16, 3 * FEET, unit="N",
                                       doc="foot 0 x, y, z, foot 1 x, y, z, ... (legs L1 R1 L2 R2 L3 R3)"))


@message(17, "JOINT_SETPOINTS", Kind.STATE, Direction.DOWN)
@dataclass(frozen=True, slots=True)
class JointSetpoints(Message):
    """Joint angle set-points for position mode."""

    position: tuple[int, ...] = field(metadata=wire(U12, JOINTS, unit="1/4095 of range",
                                        doc="0..4095 maps linearly to the joint's min_rad..max_rad"))


@message(18, "DUTY_CYCLES", Kind.STATE, Direction.DOWN)
@dataclass(frozen=True, slots=True)
class DutyCycles(Message):
    """Open-loop duty cycle of every valve, for joints in open-loop mode."""

    duty: tuple[int, ...] = field(metadata=wire(PCT, VALVES, unit="%", doc="by valve number (config)"))


@message(24, "ENABLE", Kind.TRANSACTION, Direction.DOWN)
@dataclass(frozen=True, slots=True)
class Enable(Message):
    """Set the control mode of a set of joints (the others keep theirs). A position mode given
    to a joint already in one re-arms it if the spring law disabled it for its sensor (a rail
    or a jump, LLC_STATUS fault bit 3): its pot history starts afresh."""

    txn: int = field(metadata=wire(U8, doc="transaction id"))
    joint_mask: int = field(metadata=wire(U32, hi=JOINT_MASK_ALL, doc="bit j = joint j; 24 bits used"))
    mode: int = field(metadata=wire(U8, values=MODES))


@message(25, "GAINS", Kind.TRANSACTION, Direction.DOWN)
@dataclass(frozen=True, slots=True)
class Gains(Message):
    """Gains of a joint's position law: torque = stiffness·error − damping·velocity + feedforward."""

    txn: int = field(metadata=wire(U8, doc="transaction id"))
    joint: int = field(metadata=wire(U8, lo=0, hi=JOINTS - 1, values={JOINT_ALL: "all joints"}))
    stiffness: float = field(metadata=wire(F32, unit="N·m/rad", lo=0.0, hi=1e6))
    damping: float = field(metadata=wire(F32, unit="N·m·s/rad", lo=0.0, hi=1e6))
    feedforward: float = field(metadata=wire(F16, unit="N·m", doc="torque added in mode position+ff"))


@message(26, "PARAM_SET", Kind.TRANSACTION, Direction.DOWN)
@dataclass(frozen=True, slots=True)
class ParamSet(Message):
    """Set an LLC parameter; answered by TXN_RESULT."""

    txn: int = field(metadata=wire(U8, doc="transaction id"))
    param_id: int = field(metadata=wire(U16))
    value: float = field(metadata=wire(F32))


@message(27, "PARAM_GET", Kind.TRANSACTION, Direction.DOWN)
@dataclass(frozen=True, slots=True)
class ParamGet(Message):
    """Read an LLC parameter; answered by PARAM_VALUE."""

    txn: int = field(metadata=wire(U8, doc="transaction id"))
    param_id: int = field(metadata=wire(U16))


@message(28, "ESTOP", Kind.TRANSACTION, Direction.DOWN)
@dataclass(frozen=True, slots=True)
class Estop(Message):
    """Emergency stop, above every mode: engage de-energizes every valve within two ticks of
    the LLC taking the frame, disables every joint and latches (ENABLE is refused with status
    9 and no command energizes anything; a new HELLO does not clear it; the watchdog is
    unchanged). Only release clears it, and leaves every joint disabled until an ENABLE.
    Reported in LLC_STATUS as fault bit 5 for as long as it is engaged."""

    txn: int = field(metadata=wire(U8, doc="transaction id"))
    engage: int = field(metadata=wire(U8, values=ESTOP_ACTIONS))


@message(32, "TXN_RESULT", Kind.REPLY, Direction.UP)
@dataclass(frozen=True, slots=True)
class TxnResult(Message):
    """The outcome of ENABLE, GAINS, PARAM_SET or ESTOP."""

    txn: int = field(metadata=wire(U8, doc="transaction id answered"))
    status: int = field(metadata=wire(U8, values=STATUSES))


@message(33, "PARAM_VALUE", Kind.REPLY, Direction.UP)
@dataclass(frozen=True, slots=True)
class ParamValue(Message):
    """The answer to PARAM_GET."""

    txn: int = field(metadata=wire(U8, doc="transaction id answered"))
    param_id: int = field(metadata=wire(U16))
    value: float = field(metadata=wire(F32, doc="0 unless status is ok"))
    status: int = field(metadata=wire(U8, values=STATUSES))


# --- the schema hash ---------------------------------------------------------------------

def canonical_text(message_specs: Iterable[MessageSpec]) -> str:
    """The text SCHEMA_HASH is the hash of: everything that changes bytes or ranges, no docs."""
    lines = [f"robot3 protocol {PROTOCOL_VERSION} max_payload={MAX_PAYLOAD} u12=lo,lo,hi|hi"]
    for m in sorted(message_specs, key=lambda s: s.type_id):
        lines.append(f"message {m.type_id} {m.name} {m.kind} {m.direction}")
        lines.extend(f"  {f.canonical()}" for f in m.fields)
    return "\n".join(lines) + "\n"


def schema_hash(text: str) -> int:
    """First 4 bytes of SHA-256 of the canonical text, as a big-endian u32."""
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:4], "big")


SCHEMA_HASH = schema_hash(canonical_text(specs()))
