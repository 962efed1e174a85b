"""docs/PROTOCOL.md, rendered from the catalog: `python -m protocol.docgen > docs/PROTOCOL.md`.

`render()` is pure (a test compares the committed file with it, so the docs cannot drift
from the code); only `__main__` writes, to stdout.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from protocol import catalog as cat
from protocol import errors
from protocol.codec import (
    FRAME_OVERHEAD,
    MAX_ENCODED,
    MAX_FRAME,
    FrameDecoder,
    decode_frame,
    encode,
    frame_crc,
    wire_size,
)
from protocol.fields import U12, WIRE_KEY, WIRE_TYPES, FieldSpec, named, packer, wire

# The posture loop the budget is drawn for: the config defaults (a test checks they agree).
BAUD = 115200
BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
PWM_HZ = 80
STATUS_PERIODS = 8  # LLC_STATUS every this many periods

def session_section() -> str:
    """The session layer's rules, taken from `protocol/session.py`'s docstring (written once)."""
    from protocol import session  # late: session imports the codec, which this module serves

    doc = session.__doc__ or ""
    body = doc.split("\n\n", 1)[1] if "\n\n" in doc else doc
    return body.strip() + "\n\n(From the docstring of `protocol/session.py`, which implements it.)"


COUNTER_DOCS = {
    "frames_good": "frames returned (CRC, version, type and, for `feed_messages`, payload all good)",
    "crc_failures": "chunks between delimiters whose CRC (schema hash folded in) does not match",
    "bytes_discarded": "bytes thrown away: while hunting for a delimiter and in every refused frame",
    "cobs_errors": "chunks whose COBS code bytes do not add up (a cut frame)",
    "too_long": f"chunks, or runs without a delimiter, longer than {MAX_ENCODED} bytes",
    "too_short": "chunks shorter than the smallest frame",
    "frames_repaired": "frames that failed their CRC by one flipped bit and were put right from the CRC "
                       "syndrome (`link.repair_single_bit`; see `protocol/repair.py` for what it can and "
                       "cannot repair, and its miscorrection rate)",
    "version_mismatches": "frames with a valid CRC and another protocol version",
    "unknown_types": "frames with a valid CRC and a type id this catalog does not have",
    "payload_errors": "frames with a valid CRC whose payload does not decode (`feed_messages` only)",
    "frames_recovered": "good frames found inside a bad chunk (counted in `frames_good` too)",
}


@dataclass(frozen=True)
class BudgetRow:
    direction: str
    traffic: str
    bytes_per_period: float


def byte_time_us(baud: int = BAUD) -> float:
    return 1e6 * BITS_PER_BYTE / baud


def bytes_per_period(baud: int = BAUD, pwm_hz: float = PWM_HZ) -> float:
    return baud / BITS_PER_BYTE / pwm_hz


def posture_budget(status_periods: int = STATUS_PERIODS) -> list[BudgetRow]:
    """The posture loop's traffic: a sensor frame up and forces plus set-points down, every period."""
    sensor = wire_size(cat.SensorFrame(tick=0, counts=(0,) * cat.CHANNELS))
    status = cat.message_spec(cat.LlcStatus).fixed_wire_size or 0
    forces = wire_size(cat.FootForces(force=(0.0,) * (3 * cat.FEET)))
    setpoints = wire_size(cat.JointSetpoints(position=(0,) * cat.JOINTS))
    return [
        BudgetRow("up", "SENSOR_FRAME, every period", sensor),
        BudgetRow("up", f"LLC_STATUS, every {status_periods} periods", status / status_periods),
        BudgetRow("down", "FOOT_FORCES, every period", forces),
        BudgetRow("down", "JOINT_SETPOINTS, every period", setpoints),
    ]


def _frame_section() -> list[str]:
    return [
        "## Frame", "",
        "```",
        "wire:  +------+---------------------------------------------------------+------+",
        "       | code |  the body, COBS-stuffed: no 0x00 anywhere in here       | 0x00 |",
        "       +------+---------------------------------------------------------+------+",
        "        1 byte   as long as the body                                     delimiter",
        "",
        "body:  +--------+--------+--------+------------------------+--------+--------+",
        "       | ver|id |  seq   | cr|ack |  payload, 0..200 bytes | CRC hi | CRC lo |",
        "       +--------+--------+--------+------------------------+--------+--------+",
        "        byte 0   byte 1   byte 2   bytes 3 .. 2+n           3+n      4+n",
        "```", "",
        f"A frame with an n-byte payload takes n + {FRAME_OVERHEAD} bytes on the wire: 3 header bytes, "
        "2 CRC bytes, 1 COBS code byte (the body is at most 205 bytes, below COBS's 254-byte block, "
        "so the overhead is exactly one byte) and the 0x00 delimiter. "
        f"The longest frame is {MAX_FRAME} bytes.",
        "",
        "## Header", "",
        "```",
        "  byte 0                          byte 1                          byte 2",
        "  7   6   5   4   3   2   1   0   7   6   5   4   3   2   1   0   7   6   5   4   3   2   1   0",
        "+-------+-----------------------+-------------------------------+---------------+---------------+",
        "|version|    message type id    |        sequence number        |    credit     |      ack      |",
        "+-------+-----------------------+-------------------------------+---------------+---------------+",
        "```", "",
        f"- **version** (2 bits): `PROTOCOL_VERSION` = {cat.PROTOCOL_VERSION}.",
        "- **message type id** (6 bits, 0..63): see the message table; 0 is never assigned.",
        "- **sequence number**: per direction, mod 256, assigned by the session layer to every frame.",
        "- **byte 2, uplink (LLC to HLC)**: **credit** (high 4 bits, 0..15), the command slots the "
        "LLC's receiver has free (the HLC never sends more command frames than the newest credit "
        "allows), and **ack** (low 4 bits), the low 4 bits of the last transaction id the LLC has "
        "processed.",
        "- **byte 2, downlink (HLC to LLC)**: the **sensor reference** (8 bits): the PWM period, mod "
        "256, of the newest sensor frame the HLC had taken in when it set this frame's command "
        "(the frame's first tick // ticks per period; `protocol/freshness.py`). The LLC takes a "
        "FOOT_FORCES or JOINT_SETPOINTS only when the period taking it minus that frame's period (the "
        "command's *age*: 1 when the loop keeps up) is at most `link.max_command_age_periods` "
        "(default 3); an older one is refused and counted as stale; the law keeps the newest fresh "
        "value (it still feeds the watchdog: a slow HLC is not a lost link). "
        "The LLC's loop latency, from the tick that sampled the frame's last channel to the tick "
        "that takes the command, comes from the same byte. Carrying it in the header costs no "
        "byte: the downlink keeps its 40 % free.",
        "", "The codec carries byte 2 as two 4-bit integers (credit and ack; the downlink's reference "
        "as its high and low nibble) and refuses values outside 0..15.", "",
    ]


def _crc_section() -> list[str]:
    example = cat.Heartbeat(period=1, state=cat.STATE_RUNNING)
    wire = encode(example, seq=0, credit=8, ack=0)
    frame = decode_frame(wire)
    body = bytes((cat.PROTOCOL_VERSION << 6 | frame.type_id, frame.seq, frame.credit << 4 | frame.ack))
    body += frame.payload
    crc = frame_crc(body)
    return [
        "## CRC and schema hash", "",
        "CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, not reflected, no final XOR; "
        "`binascii.crc_hqx(data, 0xFFFF)`) over the header and the payload, then continued over the "
        f"4 bytes of `SCHEMA_HASH` (big-endian u32, now **{cat.SCHEMA_HASH:#010x}**), which are not "
        "sent. The CRC goes after the payload, high byte first.", "",
        "`SCHEMA_HASH` is the first 4 bytes (big-endian) of SHA-256 of a canonical text of the catalog: "
        "the protocol version and maximum payload, then for every message its id, name, kind and "
        "direction, and for every field its name, wire type, count, unit and allowed values "
        "(`catalog.canonical_text`). Docs are not part of it. As MAVLink's CRC_EXTRA does per message, "
        "this makes two builds whose catalogs differ reject each other's frames as CRC failures "
        "instead of misreading them: a peer that shows only CRC failures and no good frames most "
        "likely runs another catalog.", "",
        "The receiver checks the CRC before it looks at anything else in the frame, then the version, "
        "then the type id, then (when decoding the message) the payload length and every field's range.",
        "", f"Example: `{example!r}` with seq 0, credit 8, ack 0:", "",
        "```",
        f"body before the CRC  {body.hex(' ')}",
        f"CRC                  {crc >> 8:02x} {crc & 0xFF:02x}",
        f"on the wire          {wire.hex(' ')}",
        "```", "",
    ]


def _cobs_section() -> list[str]:
    return [
        "## COBS and resynchronisation", "",
        "The body is stuffed with Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999): it is cut "
        "at each 0x00 into blocks, and each block is sent as one code byte (its length + 1) followed by "
        "the block; the code stands for the 0x00 that ended the block (a code of 0xFF stands for 254 "
        "data bytes and no zero, which a frame of this protocol never needs). "
        "For example `11 22 00 33` is sent as `03 11 22 02 33`, then the delimiter `00`.", "",
        "Because 0x00 appears only as the delimiter, a receiver that loses its place (noise, a cut "
        "frame, a late start) discards bytes up to the next 0x00 and is in step again: one "
        "corruption costs at most the frame it hit. The decoder goes further where it can: a frame "
        "whose delimiter was corrupted runs into the next, and garbage without a 0x00 runs into the "
        "frame after it; in both cases the intact frame is found again by following the COBS code "
        "chain (it lands exactly on the frame's end) and checking the CRC, and is counted in "
        f"`frames_recovered`. At most {MAX_ENCODED} bytes are ever held waiting for a delimiter; a "
        "longer run is counted once as `too_long` and only its newest bytes are kept.", "",
        "The streaming decoder (`codec.FrameDecoder`) never raises on bad input. It counts:", "",
        "| counter | what it counts |", "|---|---|",
        *[f"| `{name}` | {COUNTER_DOCS[name]} |" for name in FrameDecoder.COUNTERS], "",
    ]


def _types_section() -> list[str]:
    sizes = {"u12": "1.5", "text": "0..199"}
    rows = [f"| `{t.name}` | {sizes.get(t.name, t.size)} | {_cell(t.doc)} |" for t in WIRE_TYPES]
    example = (0x123, 0x456, 0x789, 0xABC)
    packed = packer(named(wire(U12, len(example))[WIRE_KEY], "example"))(example)
    return [
        "## Field encodings", "",
        "Every multi-byte value is big-endian. A field is a scalar or a fixed-count array of one type; "
        "text is the variable-length rest of the payload and only ever the last field. Encoding "
        "refuses any value outside its field's range (`EncodeError` naming message, field and "
        "value), and decoding refuses it too (`FieldDecodeError`): a duty of 101 % or a NaN never "
        "crosses the link in either direction.", "",
        "| type | bytes | meaning |", "|---|---|---|", *rows, "",
        "Half floats (`f16`, IEEE 754 binary16) are rounded to the nearest half; NaN, ±inf and "
        "|x| > 65504 are encode errors, never a silent inf.", "",
        "u12 arrays of n values (n even) take 3n/2 bytes, in two planes:", "",
        "```",
        "offset 0 .. n-1          low 8 bits of value 0, 1, ..., n-1",
        "offset n .. 3n/2 - 1     byte n + k = (value k >> 8) << 4 | (value k + n/2) >> 8",
        "",
        f"e.g. n = 4, values {' '.join(f'{v:#05x}' for v in example)}:   {packed.hex(' ')}",
        "```", "",
    ]


def _range_cell(f: FieldSpec) -> str:
    text = f.range_text()
    if f.values:
        text += " (" + ", ".join(f"{k} {v}" for k, v in f.values) + ")"
    if f.bits:
        text += " (" + ", ".join(f"bit {b} {v}" for b, v in f.bits) + ")"
    return _cell(text)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _messages_section() -> list[str]:
    specs = cat.specs()
    out = [
        "## Messages", "",
        "Type ids are stable: 1–7 link management (both directions), 8–15 LLC streams (up), "
        "16–23 latest-value state (down), 24–31 transactions (down), 32–39 replies (up). Kinds: "
        "*state* — the newest value wins, never queued behind an older one; *transaction* — "
        "carries a `txn` id, acknowledged and retransmitted by the session layer; *reply* — the "
        "answer to a transaction; *stream* — periodic, a lost one is superseded by the next. "
        "Up is LLC → HLC, down is HLC → LLC.", "",
        "| id | message | kind | direction | payload bytes | wire bytes |", "|---|---|---|---|---|---|",
    ]
    for s in specs:
        payload = f"{s.min_payload}..{s.max_payload}" if s.text else str(s.fixed_size)
        wire = f"{s.min_payload + FRAME_OVERHEAD}..{s.max_payload + FRAME_OVERHEAD}" if s.text \
            else str(s.fixed_wire_size)
        out.append(f"| {s.type_id} | [`{s.name}`](#{s.name.lower()}) | {s.kind} | {s.direction} | "
                   f"{payload} | {wire} |")
    out.append("")
    for s in specs:
        doc = " ".join(s.doc.split())
        size = (f"{s.fixed_size}-byte payload, {s.fixed_wire_size} bytes on the wire" if s.text is None else
                f"{s.min_payload}..{s.max_payload}-byte payload, {s.min_payload + FRAME_OVERHEAD}.."
                f"{s.max_payload + FRAME_OVERHEAD} bytes on the wire")
        where = f"Type id **{s.type_id}**, {s.kind}, {s.direction}, {size}; class `catalog.{s.cls.__name__}`."
        out += [f"### {s.name}", "", f"{where} {doc}", "",
                "| offset | field | type | unit | range | description |", "|---|---|---|---|---|---|"]
        offset = 0
        for f in s.fields:
            kind = f.type.name if f.count is None or f.type.name == "text" else f"{f.type.name}[{f.count}]"
            unit = _cell(f.unit) or "—"
            out.append(f"| {offset} | `{f.name}` | {kind} | {unit} | {_range_cell(f)} | {f.doc or '—'} |")
            offset += f.size
        out.append("")
    return out


def _budget_section() -> list[str]:
    per = bytes_per_period()
    rows = posture_budget()
    out = [
        f"## Link budget ({BAUD} bps, 8N1, {PWM_HZ} Hz posture loop)", "",
        f"A byte takes {BITS_PER_BYTE} bit times, {byte_time_us():.1f} µs, so one direction carries "
        f"{per:.0f} bytes per {1000 / PWM_HZ:g} ms PWM period. Every period the LLC sends a sensor "
        "frame and the HLC sends foot forces and joint set-points:", "",
        "| direction | traffic | bytes per period | share of the period |", "|---|---|---|---|",
    ]
    for direction in ("up", "down"):
        mine = [r for r in rows if r.direction == direction]
        for r in mine:
            out.append(f"| {direction} | {r.traffic} | {r.bytes_per_period:g} | "
                       f"{100 * r.bytes_per_period / per:.1f} % |")
        total = sum(r.bytes_per_period for r in mine)
        out.append(f"| {direction} | **total** | **{total:g}** | **{100 * total / per:.1f} % "
                   f"({100 - 100 * total / per:.1f} % free)** |")
    out += ["", "Transactions, replies, heartbeats and text are occasional and fit in what is free.", ""]
    return out


def _errors_section() -> list[str]:
    return [
        "## Errors", "",
        "One exception tree, `protocol.errors.ProtocolError`; every error carries the values that "
        "disagree as attributes:", "",
        "```",
        *_error_tree(),
        "```", "",
    ]


def _error_tree() -> list[str]:
    """The tree drawn in protocol/errors.py's docstring (written once, there)."""
    lines = (errors.__doc__ or "").splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip() == "ProtocolError")
    end = next(i for i in range(start, len(lines)) if not lines[i].strip())
    return [line[4:] for line in lines[start:end]]


def render() -> str:
    """The whole of docs/PROTOCOL.md."""
    lines = [
        "# The HLC↔LLC serial protocol", "",
        "<!-- Generated from protocol/catalog.py by `python -m protocol.docgen > docs/PROTOCOL.md`. "
        "Do not edit: tests/test_protocol_catalog.py fails when this file and the catalog differ. -->",
        "",
        f"Protocol version {cat.PROTOCOL_VERSION}, schema hash `{cat.SCHEMA_HASH:#010x}`, "
        f"{len(cat.MESSAGES)} messages, payloads of at most {cat.MAX_PAYLOAD} bytes.", "",
        "## Overview", "",
        "The high-level controller (HLC) and the low-level controller (LLC) talk over one serial "
        "line (115200 bps by default). Each direction is a stream of frames: COBS-stuffed, "
        "delimited by 0x00, each with a 3-byte header (version, message type, sequence number, the "
        "piggy-backed credit and ack), a payload, and a CRC-16 that also covers the catalog's "
        "schema hash. Every message is defined once, in `protocol/catalog.py`; the encoders and "
        "decoders (`protocol/codec.py`) and this document are derived from it. The layers:", "",
        "1. framing — COBS and the 0x00 delimiter (`protocol/cobs.py`);",
        "2. frames — header, payload, CRC (`protocol/codec.py`);",
        "3. messages — the catalog (`protocol/catalog.py`, `protocol/fields.py`);",
        "4. the session — handshake, supervision, state and transactions, credit "
        "(`protocol/session.py`).", "",
        *_frame_section(), *_crc_section(), *_cobs_section(), *_types_section(),
        *_messages_section(), *_budget_section(), *_errors_section(),
        "## Link behaviour (session layer)", "", session_section(), "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.stdout.write(render())
