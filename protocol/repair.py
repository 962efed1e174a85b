"""Single-bit error correction from the CRC alone: no extra byte on the wire.

CRC-16/CCITT is linear: for a body m and an error pattern e, crc(m ^ e) = crc(m) ^ crc0(e),
crc0 being the CRC of e (followed by the four zero bytes that stand for the schema hash) from
a zero initial value. So the syndrome, the CRC computed over what arrived XOR the CRC that
arrived, depends only on the error. For a one-bit error in the body it is crc0 of that bit,
and the CCITT polynomial (Hamming distance 4 up to 32751 bits) gives every body bit of a
frame its own syndrome, distinct from the 16 one-bit syndromes of an error in the CRC field.

Hence: look the syndrome up, flip that bit, and the frame is whole again. What it can and
cannot repair:
- a one-bit error in a COBS data byte (most of the frame): repaired;
- a one-bit error in the CRC bytes: the body was intact, accepted as it is;
- a one-bit error in a COBS code byte, or one that turns a byte into 0x00 (the frame is cut
  in two): not repairable, the frame is lost as before;
- two bit errors are never mistaken for one: in the data that would take an undetected
  three-bit error, which distance 4 rules out; with one of them in a COBS code byte (which
  moves zeros, so it is two or more decoded bits) it could happen, and `repair` refuses any
  frame for which such a two-bit explanation exists (about 3 % of one-bit errors in sensor
  frames are then lost instead of repaired; delivery at 1e-3 is unchanged at 99.35 %);
  three or more are mistaken for a one-bit error with a
  probability of about 8L/65536 for an L-byte body, i.e. only a frame with three or more
  flipped bits can be miscorrected. At 1e-3 of bytes hit (1.25e-4 per bit) a 74-byte sensor
  frame has three or more errors once in 15,000 frames, and is then miscorrected with
  probability ~0.9 %: about once in 1.6 million frames (5.7 hours at 80 Hz), against the
  CRC's own undetected-error rate of ~2^-16 of the corrupted frames.
The repaired frame still has to pass every other check (version, type, payload size).
"""

from __future__ import annotations

from binascii import crc_hqx
from functools import lru_cache

from protocol.catalog import SCHEMA_HASH

_SCHEMA = SCHEMA_HASH.to_bytes(4, "big")
_ZERO_SCHEMA = bytes(4)


@lru_cache(maxsize=64)
def syndromes(body_len: int) -> dict[int, int]:
    """Syndrome -> bit index (8 * byte + bit, bit 0 the least significant) for a body of
    `body_len` bytes. Built once per frame length (about a millisecond)."""
    table: dict[int, int] = {}
    for i in range(body_len):
        for bit in range(8):
            e = bytearray(body_len)
            e[i] = 1 << bit
            table[crc_hqx(_ZERO_SCHEMA, crc_hqx(bytes(e), 0))] = 8 * i + bit
    return table


def repair(buf: bytes, chunk: bytes | None = None) -> bytes | None:
    """`buf` (a COBS-decoded chunk: byte 0 the code position, then header and payload, then
    the 2 CRC bytes) with one flipped bit put right, or None if it is not a one-bit error in
    a repairable place. Runs only for frames that failed their CRC.

    `chunk`, the bytes as they arrived (COBS-encoded, without the delimiter), guards against
    the one way two flipped bits can pass for one: a flipped COBS code byte moves zeros in the
    decoded data (two or more decoded bits for one wire bit), and with one more flipped data
    bit the decoded error can mimic a one-bit syndrome (hypothesis found one: the first code
    byte and one payload bit). So the repair is refused when some single flipped code bit
    gives another consistent framing whose data is itself within one bit of a valid CRC: a
    competing explanation of at most two wire bits. Such a competitor exists for well under
    1 % of damaged frames (it needs a chain of data bytes that lands exactly on the frame's
    end and a CRC match), so the repair rate hardly changes."""
    fixed = _propose(buf)
    if fixed is None or chunk is None:
        return fixed
    return None if _competing_framing(chunk) else fixed


def _propose(buf: bytes) -> bytes | None:
    m = len(buf) - 2
    crc = crc_hqx(_SCHEMA, crc_hqx(buf[1:m], 0xFFFF))
    syndrome = crc ^ (buf[m] << 8 | buf[m + 1])
    if syndrome and not syndrome & (syndrome - 1):
        return buf  # one bit of the CRC itself: the body arrived whole
    index = syndromes(m - 1).get(syndrome)
    if index is None:
        return None
    pos = 1 + index // 8
    if buf[pos] == 0:  # a zero here was a COBS code byte: the error cannot be in it
        return None
    fixed = bytearray(buf)
    fixed[pos] ^= 1 << (index % 8)
    if fixed[pos] == 0:  # COBS never sends a zero data byte: not the error that happened
        return None
    return bytes(fixed)


def _chain(chunk: bytes, start: int, first: int) -> list[int] | None:
    """Code positions from `start` (whose code is taken as `first`) to the end, or None if
    the walk does not land exactly on the end or meets a zero."""
    n = len(chunk)
    positions = [start]
    q = start + first
    while q < n:
        code = chunk[q]
        if code == 0:
            return None
        positions.append(q)
        q += code
    return positions if q == n else None


def _competing_framing(chunk: bytes) -> bool:
    """Whether one flipped bit of a code byte frames `chunk` differently and consistently,
    with data (in `decode_aligned`'s layout) at most one bit from a valid CRC."""
    received = _chain(chunk, 0, chunk[0]) if chunk and chunk[0] else None
    if received is None:
        return False
    for k, c in enumerate(received):
        before = received[:k]
        for bit in range(8):
            alt = chunk[c] ^ (1 << bit)
            if alt == 0:
                continue
            tail = _chain(chunk, c, alt)
            if tail is None:
                continue
            data = bytearray(chunk)
            for pos in (*before, *tail):
                if pos:
                    data[pos] = 0  # every code but the first stands for a zero
            if _propose(bytes(data)) is not None or _crc_ok(data):
                return True
    return False


def _crc_ok(buf: bytes | bytearray) -> bool:
    m = len(buf) - 2
    return crc_hqx(_SCHEMA, crc_hqx(bytes(buf[1:m]), 0xFFFF)) == (buf[m] << 8 | buf[m + 1])
