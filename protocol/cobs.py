"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999): any bytes in, no 0x00 out.

The data is cut at its zero bytes into blocks; each block is sent as one code byte (block
length + 1) followed by the block, and the code stands for the zero that ended the block. A
block of 254 non-zero bytes has the code 0xFF and ends without a zero (so the overhead is at
most one byte per 254). With no 0x00 left inside an encoded frame, 0x00 can delimit frames:
a receiver that loses its place only has to wait for the next 0x00.

    encode(b"\\x11\\x22\\x00\\x33") == b"\\x03\\x11\\x22\\x02\\x33"

The encoder does not emit a trailing 0x01 block after a final 254-byte run (the form the
Wikipedia examples use); the decoder accepts both forms.
"""

from __future__ import annotations

from protocol.errors import CobsError

MAX_BLOCK = 254  # data bytes after a 0xFF code


def max_encoded_size(n: int) -> int:
    """The longest COBS encoding of n bytes (one code byte, plus one more per 254 bytes)."""
    return n + 1 + n // MAX_BLOCK


def encode(data: bytes) -> bytes:
    """The COBS encoding of `data` (no delimiter appended; it contains no 0x00)."""
    out = bytearray()
    blocks = data.split(b"\x00")
    last = len(blocks) - 1
    for i, block in enumerate(blocks):
        long_run = False
        while len(block) >= MAX_BLOCK:
            out.append(0xFF)
            out += block[:MAX_BLOCK]
            block = block[MAX_BLOCK:]
            long_run = True
        if i == last and long_run and not block:
            break  # nothing follows the 0xFF run: no zero to stand for, so no closing code
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def decode(encoded: bytes) -> bytes:
    """The data `encoded` stands for; CobsError if the code bytes do not add up.

    `encoded` is one frame without its delimiter. Slices are joined rather than copied byte
    by byte: the loop runs once per code byte, not once per data byte.
    """
    n = len(encoded)
    if n == 0:
        raise CobsError("empty frame (the shortest encoding is one code byte)", 0)
    zero = encoded.find(0)
    if zero >= 0:
        raise CobsError("0x00 inside a frame", zero)
    parts: list[bytes] = []
    p = 0
    while True:
        code = encoded[p]
        q = p + code
        if q > n:
            raise CobsError(f"code {code:#04x} needs {code - 1} data bytes, {n - p - 1} left", p)
        parts.append(encoded[p + 1:q])
        if q == n:
            return b"".join(parts)
        if code != 0xFF:
            parts.append(b"\x00")
        p = q


def decode_aligned(encoded: bytes) -> bytes | None:
    """`decode` for a frame already split at 0x00 (the framer's hot path); None if malformed.

    Byte i + 1 of the result is data byte i (byte 0 means nothing), and up to 254 bytes the
    result is exactly as long as `encoded`: a caller indexes it like the encoding and needs
    no extra copy. A frame of
    at most 254 bytes cannot hold a 0xFF block, so every code but the last stands for a
    zero: the data is the encoding with each later code byte set to 0, one store per zero.
    """
    n = len(encoded)
    if n == 0 or n > MAX_BLOCK:
        try:
            return b"\x00" + decode(encoded) if n else None
        except CobsError:
            return None
    p = encoded[0]
    if p == n:
        return encoded  # no zero in the data: the common case, nothing to undo
    out = bytearray(encoded)
    while p < n:
        code = out[p]
        if code == 0:
            return None
        out[p] = 0
        p += code
    if p > n:
        return None
    return bytes(out)
