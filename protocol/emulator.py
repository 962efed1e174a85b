"""The link emulator core: a serial line in virtual time, as a deterministic step function.

Time is passed in (integer nanoseconds) and never read from a clock; there is no I/O. The
lockstep simulator drives an `EmulatedLink` with its own virtual time, and `protocol.relay`
drives the same core with the monotonic clock between two real processes, so the bytes on the
emulated wire are the same in both modes.

Timing model (one direction, `EmulatedLine`):

- A byte occupies the wire for `bits_per_byte` bit times (8N1 = 10 bits: 86.806 µs at
  115200 baud). Bytes written while the line is still transmitting queue behind it and are sent
  back to back; a byte written to an idle line starts at `now`.
- Back-to-back bytes form a *run* that starts at an integer time `run_start`; byte `r` of the
  run ends at `run_start + (r + 1) * bits * 10**9 // baud` and is delivered `latency_ns` later.
  Every time is computed from the run start with exact integer arithmetic, so hours of
  continuous streaming never drift (summing a rounded 86806 ns per byte would be 4.4 ms off
  after 10**7 bytes).
- Impairments are applied as bytes are delivered, in stream order: cuts (a byte any part of
  whose time on the wire overlaps a cut window is lost), drops (each byte lost with
  `drop_rate`), bit errors (each data bit flipped with `bit_error_rate`). Bit errors hit data
  bits only; start, stop and parity bits only cost time (a UART mostly delivers a byte with a
  framing error anyway, and a lost byte is what `drop_rate` is for).
- The writer and the reader each keep their own clock (a lockstep simulator steps the two ends
  in turn); a write is refused only if its first byte would land at or before a time the reader
  has already read, which would be a scheduling bug.
- The random draws are indexed by the byte's position in the stream (the gap to the next flipped
  bit or dropped byte is drawn from a geometric distribution), so what arrives depends only on
  the seed, the config and the bytes written, never on how writes and reads were chunked or
  timed (cuts excepted: they are about time).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from itertools import compress
from operator import not_

from protocol.errors import ProtocolError

PARITIES = ("none", "even", "odd", "mark", "space")

# "No further event" for the geometric samplers: larger than any stream index can get.
_NEVER = 1 << 63


class LinkError(ProtocolError):
    """Base of every link failure (emulator and transports); part of the package's one tree."""


class LinkConfigError(LinkError, ValueError):
    """A `LineConfig` value is out of range; names the field, what was expected and what was got."""

    def __init__(self, field: str, expected: str, got: object) -> None:
        super().__init__(f"LineConfig.{field}: expected {expected}, got {got!r}")
        self.field = field
        self.expected = expected
        self.got = got


class LinkTimeError(LinkError, ValueError):
    """A line was driven with a time earlier than one it has already seen."""


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_rate(value: object) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and 0.0 <= value <= 1.0
    )


@dataclass(frozen=True, slots=True)
class LineConfig:
    """One direction of a serial line: framing, speed and impairments. Validated on creation."""

    baud: int = 115200
    data_bits: int = 8
    stop_bits: int = 1
    parity: str = "none"
    latency_ns: int = 0  # fixed propagation delay added to every byte
    bit_error_rate: float = 0.0  # per data bit
    drop_rate: float = 0.0  # per byte
    cuts: tuple[tuple[int, int], ...] = ()  # [start_ns, end_ns) windows when the wire is dead
    tx_buffer_bytes: int = 4096  # the sender's UART/driver buffer
    seed: int = 0

    def __post_init__(self) -> None:
        if not _is_int(self.baud) or self.baud <= 0:
            raise LinkConfigError("baud", "an integer > 0", self.baud)
        if not _is_int(self.data_bits) or not 5 <= self.data_bits <= 8:
            raise LinkConfigError("data_bits", "an integer 5..8", self.data_bits)
        if not _is_int(self.stop_bits) or self.stop_bits not in (1, 2):
            raise LinkConfigError("stop_bits", "1 or 2", self.stop_bits)
        if self.parity not in PARITIES:
            raise LinkConfigError("parity", f"one of {', '.join(PARITIES)}", self.parity)
        if not _is_int(self.latency_ns) or self.latency_ns < 0:
            raise LinkConfigError("latency_ns", "an integer >= 0", self.latency_ns)
        if not _is_rate(self.bit_error_rate):
            raise LinkConfigError("bit_error_rate", "a number in [0, 1]", self.bit_error_rate)
        if not _is_rate(self.drop_rate):
            raise LinkConfigError("drop_rate", "a number in [0, 1]", self.drop_rate)
        if not _is_int(self.tx_buffer_bytes) or self.tx_buffer_bytes < 1:
            raise LinkConfigError("tx_buffer_bytes", "an integer >= 1", self.tx_buffer_bytes)
        if not _is_int(self.seed):
            raise LinkConfigError("seed", "an integer", self.seed)
        if not isinstance(self.cuts, tuple | list):
            raise LinkConfigError("cuts", "a tuple of (start_ns, end_ns) pairs", self.cuts)
        for i, cut in enumerate(self.cuts):
            ok = (
                isinstance(cut, tuple | list)
                and len(cut) == 2
                and all(_is_int(t) for t in cut)
                and 0 <= cut[0] < cut[1]
            )
            if not ok:
                raise LinkConfigError(f"cuts[{i}]", "(start_ns, end_ns) integers, 0 <= start < end", cut)
        # Lists are accepted for convenience; stored as tuples so the config stays hashable.
        object.__setattr__(self, "cuts", tuple((int(s), int(e)) for s, e in self.cuts))

    @property
    def bits_per_byte(self) -> int:
        return 1 + self.data_bits + (self.parity != "none") + self.stop_bits

    @property
    def byte_time_ns(self) -> float:
        """For display only; exact times come from `transmit_ns`."""
        return self.bits_per_byte * 1e9 / self.baud

    def transmit_ns(self, n_bytes: int) -> int:
        """Time n back-to-back bytes occupy the wire, floored to whole ns (exact, no drift)."""
        return n_bytes * self.bits_per_byte * 1_000_000_000 // self.baud


class _Chunk:
    """Bytes from one write, not yet all delivered; delivery times follow from the run."""

    __slots__ = ("data", "index", "offset", "run_index", "run_start")

    def __init__(self, run_start: int, run_index: int, data: bytes, index: int) -> None:
        self.run_start = run_start
        self.run_index = run_index  # position in the run of the first undelivered byte
        self.data = data
        self.offset = 0  # bytes of `data` already delivered
        self.index = index  # stream position of the first undelivered byte


class EmulatedLine:
    """One direction of a serial line in virtual time. Not thread-safe.

    The writer and the reader each have their own clock, and each must not go backwards (in a
    lockstep simulator the two ends are stepped in turn, so the reader may already be ahead of
    the writer or behind it). The one combination refused is causal nonsense: a write whose
    first byte would land at or before a time the reader has already read.
    """

    def __init__(self, config: LineConfig | None = None, label: str = "line") -> None:
        self.config = config if config is not None else LineConfig()
        self.label = label
        c = self.config
        self._baud = c.baud
        self._bit_ns = c.bits_per_byte * 1_000_000_000  # numerator of the exact byte time
        self._latency = c.latency_ns
        self._data_bits = c.data_bits
        self._capacity = c.tx_buffer_bytes
        self._cuts = _merge(c.cuts)
        # Fewer than 8 data bits: the wire cannot carry the high bits at all.
        self._mask = None if c.data_bits == 8 else bytes(b & ((1 << c.data_bits) - 1) for b in range(256))
        self._clean = not (c.bit_error_rate or c.drop_rate or self._cuts or self._mask)
        # Separate generators per impairment so enabling drops does not change which bits flip.
        self._bit_rng = random.Random(f"robot3-link:{c.seed}:{label}:bits")
        self._drop_rng = random.Random(f"robot3-link:{c.seed}:{label}:drops")
        self._log_bit = _log_keep(c.bit_error_rate)
        self._log_drop = _log_keep(c.drop_rate)
        self._next_flip = _first_event(self._bit_rng, c.bit_error_rate, self._log_bit)
        self._next_drop = _first_event(self._drop_rng, c.drop_rate, self._log_drop)
        self._chunks: deque[_Chunk] = deque()
        self._run_start = 0
        self._run_len = 0
        self._index = 0  # stream position of the next byte written
        self._write_now = 0  # the writer's clock: last write
        self._read_now = -1  # the reader's clock: last read (-1: never read)
        self.bytes_written = 0
        self.bytes_delivered = 0
        self.bytes_corrupted = 0
        self.bits_flipped = 0
        self.bytes_dropped = 0
        self.bytes_cut = 0
        self.overflow_bytes = 0

    # -- driving the line ------------------------------------------------------------------

    def write(self, now_ns: int, data: bytes | bytearray | memoryview) -> int:
        """Queue `data` for transmission at `now_ns`; return how many bytes the buffer accepted.

        Bytes beyond the sender's buffer (`tx_buffer_bytes` minus what is still being sent) are
        refused and counted in `overflow_bytes`, as a non-blocking write to a full UART would be.
        """
        self._check(now_ns, self._write_now, "write")
        self._write_now = now_ns
        n = len(data)
        if n == 0:
            return 0
        # Still transmitting (exact comparison against the rational end of the run): queue
        # behind it. Otherwise the line is idle and this byte starts a new run now.
        if (now_ns - self._run_start) * self._baud < self._run_len * self._bit_ns:
            run_start, run_index = self._run_start, self._run_len
        else:
            run_start, run_index = now_ns, 0
        first_due = run_start + (run_index + 1) * self._bit_ns // self._baud + self._latency
        if first_due <= self._read_now:
            raise LinkTimeError(
                f"{self.label}: write at {now_ns} ns: expected its first byte to land after the last "
                f"read ({self._read_now} ns), got {first_due} ns (the reader is ahead of the writer)"
            )
        free = self._capacity - self._queued(now_ns)
        if n > free:
            self.overflow_bytes += n - free
            n = free
            if n <= 0:
                return 0
            data = data[:n]
        if run_index == 0:
            self._run_start = run_start
            self._run_len = 0
        self._chunks.append(_Chunk(self._run_start, run_index, bytes(data), self._index))
        self._run_len += n
        self._index += n
        self.bytes_written += n
        return n

    def read(self, now_ns: int) -> bytes:
        """Every byte delivered by `now_ns` (in order), with the impairments applied."""
        self._check(now_ns, self._read_now, "read")
        self._read_now = now_ns
        chunks = self._chunks
        if not chunks:
            return b""
        horizon = now_ns - self._latency
        baud, bit_ns = self._baud, self._bit_ns
        parts: list[bytes] = []
        while chunks:
            c = chunks[0]
            elapsed = horizon - c.run_start
            if elapsed < 0:
                break
            # Run bytes r with run_start + (r + 1) * bit_ns // baud <= horizon.
            n = ((elapsed + 1) * baud - 1) // bit_ns - c.run_index
            if n <= 0:
                break
            left = len(c.data) - c.offset
            whole = n >= left
            if whole:
                n = left
                chunks.popleft()
            part = c.data if c.offset == 0 and whole else c.data[c.offset : c.offset + n]
            if not self._clean:
                part = self._impair(part, c.index, c.run_start, c.run_index)
            parts.append(part)
            if not whole:
                c.offset += n
                c.run_index += n
                c.index += n
                break
        out = parts[0] if len(parts) == 1 else b"".join(parts)
        self.bytes_delivered += len(out)
        return out

    # -- queries (for schedulers and the relay) ---------------------------------------------

    def next_delivery_ns(self) -> int | None:
        """When the next undelivered byte lands (it may turn out lost), or None if none queued."""
        if not self._chunks:
            return None
        c = self._chunks[0]
        return c.run_start + (c.run_index + 1) * self._bit_ns // self._baud + self._latency

    def busy_until_ns(self) -> int:
        """When the last byte written finishes transmission (in the past when the line is idle)."""
        return self._run_start + self._run_len * self._bit_ns // self._baud

    def queued_bytes(self, now_ns: int) -> int:
        """Bytes still in the sender's buffer at `now_ns` (transmission not finished)."""
        self._check(now_ns, self._write_now, "sender query")
        return self._queued(now_ns)

    def free_bytes(self, now_ns: int) -> int:
        """How many bytes a write at `now_ns` would accept."""
        return self._capacity - self.queued_bytes(now_ns)

    def next_transmit_end_ns(self, now_ns: int) -> int | None:
        """When the byte now on the wire finishes (buffer space frees), or None if idle."""
        self._check(now_ns, self._write_now, "sender query")
        finished = self._finished(now_ns)
        if finished >= self._run_len:
            return None
        return self._run_start + (finished + 1) * self._bit_ns // self._baud

    def in_flight_bytes(self) -> int:
        """Bytes written but not yet delivered (queued, on the wire, or within the latency)."""
        return self._index - self._delivered_index()

    def counters(self) -> dict[str, int]:
        return {
            "bytes_written": self.bytes_written,
            "bytes_delivered": self.bytes_delivered,
            "bytes_corrupted": self.bytes_corrupted,
            "bits_flipped": self.bits_flipped,
            "bytes_dropped": self.bytes_dropped,
            "bytes_cut": self.bytes_cut,
            "overflow_bytes": self.overflow_bytes,
        }

    # -- internals ---------------------------------------------------------------------------

    def _check(self, now_ns: int, floor: int, what: str) -> None:
        if now_ns < floor:
            raise LinkTimeError(
                f"{self.label}: {what} time went backwards: expected now_ns >= {floor}, got {now_ns}"
            )

    def _finished(self, now_ns: int) -> int:
        """Bytes of the current run whose transmission has ended by `now_ns`."""
        elapsed = now_ns - self._run_start
        return min(self._run_len, ((elapsed + 1) * self._baud - 1) // self._bit_ns)

    def _queued(self, now_ns: int) -> int:
        return self._run_len - self._finished(now_ns)

    def add_cut(self, start_ns: int, end_ns: int) -> None:
        """Cut the wire for [start_ns, end_ns) of line time from now on (a cable pulled while the
        line runs): bytes not yet delivered whose wire time overlaps it are lost, as with a
        configured cut. Not for the past: bytes already delivered stay delivered."""
        if not (isinstance(start_ns, int) and isinstance(end_ns, int) and 0 <= start_ns < end_ns):
            raise LinkConfigError("cut", "(start_ns, end_ns) integers, 0 <= start < end", (start_ns, end_ns))
        self._cuts = _merge((*self._cuts, (start_ns, end_ns)))
        self._clean = False

    def _delivered_index(self) -> int:
        return self._chunks[0].index if self._chunks else self._index

    def _impair(self, part: bytes, first: int, run_start: int, run_index: int) -> bytes:
        """Apply cuts, drops and bit errors to bytes at stream positions first .. first+len-1."""
        n = len(part)
        end = first + n
        lost: bytearray | None = None  # 1 = cut, 2 = dropped
        for cut_start, cut_end in self._cuts:
            lo, hi = self._overlap(cut_start, cut_end, run_start)
            lo, hi = max(lo, run_index), min(hi, run_index + n)
            if lo < hi:
                if lost is None:
                    lost = bytearray(n)
                lost[lo - run_index : hi - run_index] = b"\x01" * (hi - lo)
        # Drops and flips consume their draws even on lost bytes: positions, not survivors,
        # index the random streams (see the module docstring).
        while self._next_drop < end:
            if lost is None:
                lost = bytearray(n)
            pos = self._next_drop - first
            if not lost[pos]:
                lost[pos] = 2
            self._next_drop += 1 + _gap(self._drop_rng, self._log_drop)
        buf: bytearray | None = None
        bits = self._data_bits
        end_bit = end * bits
        last = -1
        while self._next_flip < end_bit:
            byte, bit = divmod(self._next_flip, bits)
            pos = byte - first
            if lost is None or not lost[pos]:
                if buf is None:
                    buf = bytearray(part if self._mask is None else part.translate(self._mask))
                buf[pos] ^= 1 << bit
                self.bits_flipped += 1
                if pos != last:
                    self.bytes_corrupted += 1
                    last = pos
            self._next_flip += 1 + _gap(self._bit_rng, self._log_bit)
        data: bytes | bytearray = buf if buf is not None else (
            part if self._mask is None else part.translate(self._mask)
        )
        if lost is None:
            return bytes(data)
        cut = lost.count(1)
        self.bytes_cut += cut
        self.bytes_dropped += n - cut - lost.count(0)
        return bytes(compress(data, map(not_, lost)))

    def _overlap(self, cut_start: int, cut_end: int, run_start: int) -> tuple[int, int]:
        """Run indices [lo, hi) of the bytes whose time on the wire overlaps [cut_start, cut_end)."""
        baud, bit_ns = self._baud, self._bit_ns
        # Byte r ends after cut_start:  (r + 1) * bit_ns // baud > cut_start - run_start.
        lo = -((-(cut_start - run_start + 1) * baud) // bit_ns) - 1
        # Byte r starts before cut_end: r * bit_ns // baud < cut_end - run_start.
        hi = ((cut_end - run_start) * baud - 1) // bit_ns + 1
        return lo, hi


class EmulatedLink:
    """A duplex serial link: two independent lines, a->b and b->a.

    One config may serve both directions; each line's random streams are keyed by its label,
    so the two directions never see the same corruption pattern.
    """

    def __init__(self, config: LineConfig | None = None, config_ba: LineConfig | None = None) -> None:
        self.a_to_b = EmulatedLine(config, label="a->b")
        self.b_to_a = EmulatedLine(config_ba if config_ba is not None else config, label="b->a")

    def add_cut(self, start_ns: int, end_ns: int) -> None:
        """Both directions dead for [start_ns, end_ns) of line time (`EmulatedLine.add_cut`)."""
        self.a_to_b.add_cut(start_ns, end_ns)
        self.b_to_a.add_cut(start_ns, end_ns)

    def next_delivery_ns(self) -> int | None:
        times = [t for t in (self.a_to_b.next_delivery_ns(), self.b_to_a.next_delivery_ns()) if t is not None]
        return min(times) if times else None

    def counters(self) -> dict[str, dict[str, int]]:
        return {"a_to_b": self.a_to_b.counters(), "b_to_a": self.b_to_a.counters()}


def _merge(cuts: tuple[tuple[int, int], ...]) -> tuple[tuple[int, int], ...]:
    merged: list[tuple[int, int]] = []
    for start, end in sorted(cuts):
        if merged and start <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], end))
        else:
            merged.append((start, end))
    return tuple(merged)


def _log_keep(rate: float) -> float:
    """log(1 - rate), the geometric sampler's scale; -inf at rate 1 (every trial an event)."""
    return -math.inf if rate >= 1.0 else math.log1p(-rate)


def _gap(rng: random.Random, log_keep: float) -> int:
    """Trials before the next event: P(gap >= k) = (1 - rate)**k (inverse-CDF geometric)."""
    return int(math.log(1.0 - rng.random()) / log_keep)


def _first_event(rng: random.Random, rate: float, log_keep: float) -> int:
    return _NEVER if rate <= 0.0 else _gap(rng, log_keep)
