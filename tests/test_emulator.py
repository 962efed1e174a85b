"""The link emulator core (`protocol.emulator`): exact virtual-time delivery, impairments, determinism.

Everything here runs in virtual time; nothing depends on the machine's speed. Statistical checks
use a Bernstein bound on the binomial count with a failure probability of 1e-9 per check, so a
failure means a bug, not bad luck.
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.emulator import (
    EmulatedLine,
    EmulatedLink,
    LineConfig,
    LinkConfigError,
    LinkError,
    LinkTimeError,
)

DELTA = 1e-9  # accepted probability that a correct emulator fails one statistical check


def binomial_bound(n: int, p: float, delta: float = DELTA) -> float:
    """t with P(|Bin(n, p) - np| >= t) <= delta (Bernstein's inequality)."""
    log_term = math.log(2.0 / delta)
    var = n * p * (1.0 - p)
    return log_term / 3.0 + math.sqrt((log_term / 3.0) ** 2 + 2.0 * var * log_term)


def byte_ns(cfg: LineConfig, i: int) -> int:
    """End of byte i of a run started at 0, the issue's formula."""
    return (i + 1) * cfg.bits_per_byte * 1_000_000_000 // cfg.baud


def reference_delivery(writes: list[tuple[int, int]], cfg: LineConfig) -> list[int]:
    """Delivery time of every byte, computed independently with exact rationals."""
    byte_time = Fraction(cfg.bits_per_byte * 1_000_000_000, cfg.baud)
    end: Fraction | None = None
    times = []
    for t, n in writes:
        for _ in range(n):
            start = Fraction(t) if end is None or t >= end else end
            end = start + byte_time
            times.append(math.floor(end) + cfg.latency_ns)
    return times


def pattern(n: int) -> bytes:
    return bytes((i * 37 + 11) & 0xFF for i in range(n))


# ---- timing ------------------------------------------------------------------------------------
@pytest.mark.parametrize("baud", [9600, 115200, 1_000_000])
@pytest.mark.parametrize("latency_ns", [0, 1_000_000])
@pytest.mark.parametrize("t0", [0, 123_456_789])
def test_a_frame_lands_byte_i_at_t_plus_i_plus_1_byte_times_plus_latency(
        baud: int, latency_ns: int, t0: int) -> None:
    cfg = LineConfig(baud=baud, latency_ns=latency_ns)
    line = EmulatedLine(cfg)
    frame = pattern(74)
    assert line.write(t0, frame) == 74
    for i in range(74):
        due = t0 + byte_ns(cfg, i) + latency_ns
        assert line.next_delivery_ns() == due
        assert line.read(due - 1) == b""
        assert line.read(due) == frame[i : i + 1]
    assert line.next_delivery_ns() is None
    assert line.busy_until_ns() == t0 + byte_ns(cfg, 73)


def test_8n1_at_115200_is_86_806_us_per_byte() -> None:
    cfg = LineConfig()
    assert cfg.bits_per_byte == 10
    assert cfg.byte_time_ns == pytest.approx(86_805.56, abs=0.01)
    assert cfg.transmit_ns(144) == 12_500_000  # the seed's 144 bytes per 12.5 ms PWM period


def test_parity_and_two_stop_bits_lengthen_the_byte() -> None:
    cfg = LineConfig(baud=100_000, parity="even", stop_bits=2)
    assert cfg.bits_per_byte == 12
    line = EmulatedLine(cfg)
    line.write(0, b"ab")
    assert line.next_delivery_ns() == 120_000
    assert line.read(240_000) == b"ab"


def test_back_to_back_writes_queue_behind_each_other() -> None:
    cfg = LineConfig(baud=115200)
    line = EmulatedLine(cfg)
    line.write(0, b"0123456789")
    t = byte_ns(cfg, 2)  # while byte 3 is on the wire
    line.write(t, b"abcde")
    assert line.queued_bytes(t) == 7 + 5
    # "a" is byte 10 of the same run: no gap, and no rounding restart at t.
    assert line.read(byte_ns(cfg, 10) - 1) == b"0123456789"
    assert line.read(byte_ns(cfg, 10)) == b"a"
    assert line.read(byte_ns(cfg, 14)) == b"bcde"


def test_a_write_at_the_floored_end_of_a_fractional_byte_still_queues() -> None:
    """At 115200 baud byte 0 ends at 86805.55 ns: at 86805 the line is still busy, so the next
    byte continues the run (ends 173611) rather than restarting at 86805 (would end 173610)."""
    line = EmulatedLine(LineConfig(baud=115200))
    line.write(0, b"a")
    assert line.busy_until_ns() == 86_805
    line.write(86_805, b"b")
    assert line.read(173_610) == b"a"
    assert line.read(173_611) == b"b"


def test_an_idle_line_restarts_at_now() -> None:
    cfg = LineConfig(baud=115200)
    line = EmulatedLine(cfg)
    line.write(0, b"x")
    assert line.read(10**6) == b"x"
    line.write(10**6, b"yz")
    assert line.next_delivery_ns() == 10**6 + byte_ns(cfg, 0)
    assert line.read(10**6 + byte_ns(cfg, 1)) == b"yz"


def test_read_returns_nothing_early() -> None:
    line = EmulatedLine(LineConfig(baud=100_000, latency_ns=500_000))
    line.write(1_000, b"hello")
    for t in (1_000, 50_000, 100_999, 600_999):
        assert line.read(t) == b""
    assert line.read(601_000) == b"h"
    assert line.in_flight_bytes() == 4


def test_no_drift_after_ten_million_bytes() -> None:
    """10**7 bytes streamed in 10**4 writes, each landing 1 ns before the line would go idle."""
    cfg = LineConfig(baud=115200)
    line = EmulatedLine(cfg)
    chunk = bytes(1000)
    delivered = 0
    for j in range(10_000):
        t = cfg.transmit_ns(j * 1000) - 1 if j else 0
        delivered += len(line.read(t))
        assert line.write(t, chunk) == 1000
    last = 10**7 * 10 * 10**9 // 115200  # 868_055_555_555 ns, exactly
    assert last == 868_055_555_555
    assert line.busy_until_ns() == last
    delivered += len(line.read(last - 1))
    assert delivered == 10**7 - 1
    assert line.read(last) == b"\0"
    # Summing a per-byte time rounded to the ns would be this far off: what the design avoids.
    assert 10**7 * round(cfg.byte_time_ns) - last == 4_444_445


@settings(max_examples=60, deadline=None)
@given(
    baud=st.sampled_from([300, 9600, 115200, 1_000_000, 3_000_001]),
    latency_ns=st.integers(0, 5_000_000),
    writes=st.lists(st.tuples(st.integers(0, 400_000), st.integers(1, 40)), min_size=1, max_size=25),
)
def test_delivery_times_match_an_exact_rational_model(
        baud: int, latency_ns: int, writes: list[tuple[int, int]]) -> None:
    cfg = LineConfig(baud=baud, latency_ns=latency_ns, tx_buffer_bytes=10**6)
    absolute: list[tuple[int, int]] = []
    t = 0
    for gap, n in writes:
        t += gap
        absolute.append((t, n))
    ref = reference_delivery(absolute, cfg)
    data = pattern(len(ref))
    # Events in time order: writes, and reads at every due time and 1 ns before it.
    events = [(t, 1, n) for t, n in absolute] + [(q, 0, 0) for r in ref for q in (r - 1, r)]
    events.sort(key=lambda e: (e[0], e[1]))
    line = EmulatedLine(cfg)
    got = b""
    written = 0
    for when, kind, n in events:
        if kind == 1:
            assert line.write(when, data[written : written + n]) == n
            written += n
        else:
            got += line.read(when)
            assert len(got) == sum(1 for r in ref[:written] if r <= when)
        expected_next = ref[len(got)] if len(got) < written else None
        assert line.next_delivery_ns() == expected_next
    assert got == data


# ---- impairments -------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(data=st.binary(min_size=1, max_size=3000), chunk=st.integers(1, 300), seed=st.integers())
def test_ber_zero_is_lossless_and_exact(data: bytes, chunk: int, seed: int) -> None:
    cfg = LineConfig(seed=seed, tx_buffer_bytes=4096)
    line = EmulatedLine(cfg)
    got = b""
    t = 0
    for i in range(0, len(data), chunk):
        got += line.read(t)
        line.write(t, data[i : i + chunk])
        t = line.busy_until_ns()
    got += line.read(t)
    assert got == data
    c = line.counters()
    assert c["bytes_written"] == c["bytes_delivered"] == len(data)
    assert c["bits_flipped"] == c["bytes_corrupted"] == c["bytes_dropped"] == c["bytes_cut"] == 0


def send_all(cfg: LineConfig, data: bytes, label: str = "line") -> tuple[bytes, EmulatedLine]:
    line = EmulatedLine(cfg, label=label)
    line.write(0, data)
    return line.read(cfg.transmit_ns(len(data)) + cfg.latency_ns), line


def test_ber_of_1e3_over_a_million_bits_is_within_the_binomial_bound() -> None:
    n_bytes, ber = 125_000, 1e-3
    data = pattern(n_bytes)
    got, line = send_all(LineConfig(bit_error_rate=ber, seed=7, tx_buffer_bytes=n_bytes), data)
    flips = sum((a ^ b).bit_count() for a, b in zip(data, got, strict=True))
    assert flips == line.bits_flipped
    assert line.bytes_corrupted == sum(a != b for a, b in zip(data, got, strict=True))
    n_bits = n_bytes * 8
    assert abs(flips - n_bits * ber) < binomial_bound(n_bits, ber)


@settings(max_examples=15, deadline=None)
@given(ber=st.floats(1e-4, 0.05), seed=st.integers(0, 2**32))
def test_ber_property_flipped_fraction_is_within_the_binomial_bound(ber: float, seed: int) -> None:
    n_bytes = 25_000
    data = bytes(n_bytes)  # zeros: every 1 bit received is a flip
    got, line = send_all(LineConfig(bit_error_rate=ber, seed=seed, tx_buffer_bytes=n_bytes), data)
    flips = sum(b.bit_count() for b in got)
    assert flips == line.bits_flipped
    assert abs(flips - 8 * n_bytes * ber) < binomial_bound(8 * n_bytes, ber)


def test_bit_errors_hit_every_bit_position_alike() -> None:
    n_bytes, ber = 125_000, 0.01
    got, _ = send_all(LineConfig(bit_error_rate=ber, seed=3, tx_buffer_bytes=n_bytes), bytes(n_bytes))
    for bit in range(8):
        count = sum((b >> bit) & 1 for b in got)
        assert abs(count - n_bytes * ber) < binomial_bound(n_bytes, ber, DELTA / 8), bit


def test_ber_one_inverts_every_data_bit() -> None:
    got, line = send_all(LineConfig(bit_error_rate=1.0), b"\x00\xff\x0f\xa5")
    assert got == b"\xff\x00\xf0\x5a"
    assert (line.bits_flipped, line.bytes_corrupted) == (32, 4)


def test_seven_data_bits_cannot_carry_the_high_bit() -> None:
    got, _ = send_all(LineConfig(data_bits=7), b"\xff\x80\x41")
    assert got == b"\x7f\x00\x41"
    got, line = send_all(LineConfig(data_bits=7, bit_error_rate=1.0), b"\x00")
    assert (got, line.bits_flipped) == (b"\x7f", 7)


def is_subsequence(small: bytes, big: bytes) -> bool:
    it = iter(big)
    return all(any(b == x for x in it) for b in small)


def test_drops_lose_whole_bytes_at_the_configured_rate_and_are_counted() -> None:
    n_bytes, rate = 100_000, 0.01
    data = pattern(n_bytes)
    got, line = send_all(LineConfig(drop_rate=rate, seed=11, tx_buffer_bytes=n_bytes), data)
    assert line.bytes_dropped == n_bytes - len(got) == n_bytes - line.bytes_delivered
    assert abs(line.bytes_dropped - n_bytes * rate) < binomial_bound(n_bytes, rate)
    assert is_subsequence(got, data)
    assert line.bits_flipped == 0


def test_drop_rate_one_loses_everything() -> None:
    got, line = send_all(LineConfig(drop_rate=1.0), b"abc")
    assert got == b""
    assert (line.bytes_written, line.bytes_dropped, line.bytes_delivered) == (3, 3, 0)


def test_a_cut_loses_exactly_the_bytes_on_the_wire_during_it() -> None:
    # 100_000 baud 8N1: byte i is on the wire during [i * 100 us, (i + 1) * 100 us).
    cfg = LineConfig(baud=100_000, cuts=((250_000, 450_000),))
    got, line = send_all(cfg, bytes(range(10)))
    assert got == bytes([0, 1, 5, 6, 7, 8, 9])
    assert (line.bytes_cut, line.bytes_dropped) == (3, 0)


def test_cut_boundaries_are_half_open() -> None:
    got, line = send_all(LineConfig(baud=100_000, cuts=((200_000, 300_000),)), bytes(range(5)))
    assert got == bytes([0, 1, 3, 4])
    assert line.bytes_cut == 1


def test_a_cut_in_idle_time_loses_nothing_and_cuts_apply_to_wire_time_not_arrival() -> None:
    cfg = LineConfig(baud=100_000, latency_ns=1_000_000, cuts=((50_000, 60_000), (2_000_000, 2_100_000)))
    line = EmulatedLine(cfg)
    line.write(100_000, b"ab")  # on the wire 100..300 us, lands 1.2 and 1.3 ms
    assert line.read(1_300_000) == b"ab"
    line.write(1_950_000, b"cde")  # c: 1.95..2.05 ms (cut), d: 2.05..2.15 (cut), e: 2.15..2.25
    assert line.read(10**7) == b"e"
    assert line.bytes_cut == 2


def test_a_cut_added_while_the_line_runs_loses_what_crosses_it_from_then_on() -> None:
    """A cable pulled at a time the caller chooses (`python -m protocol.relay --cut-on-signal`):
    bytes already delivered stay delivered; those on the wire during the cut are lost."""
    line = EmulatedLine(LineConfig(baud=100_000))
    line.write(0, bytes(range(3)))  # 0..300 us
    assert line.read(300_000) == bytes(range(3))
    line.add_cut(400_000, 600_000)
    line.write(300_000, bytes(range(3, 8)))  # byte i on the wire [i * 100 us, (i + 1) * 100 us)
    assert line.read(10**7) == bytes([3, 6, 7]) and line.bytes_cut == 2
    with pytest.raises(LinkConfigError, match="cut"):
        line.add_cut(5, 5)


def test_overlapping_cuts_are_merged_and_counted_once() -> None:
    cfg = LineConfig(baud=100_000, cuts=[(100_000, 300_000), (250_000, 400_000)])  # type: ignore[arg-type]
    assert cfg.cuts == ((100_000, 300_000), (250_000, 400_000))
    got, line = send_all(cfg, bytes(range(6)))
    assert got == bytes([0, 4, 5])
    assert line.bytes_cut == 3


def test_cuts_and_drops_and_errors_account_for_every_byte() -> None:
    cfg = LineConfig(baud=100_000, drop_rate=0.05, bit_error_rate=0.01, seed=5,
                     cuts=((1_000_000, 3_000_000),), tx_buffer_bytes=10_000)
    got, line = send_all(cfg, pattern(10_000))
    c = line.counters()
    assert c["bytes_written"] == c["bytes_delivered"] + c["bytes_dropped"] + c["bytes_cut"]
    assert c["bytes_cut"] == 20
    assert len(got) == c["bytes_delivered"]


def test_bit_errors_on_cut_bytes_are_not_counted_as_delivered_flips() -> None:
    cfg = LineConfig(baud=100_000, bit_error_rate=0.05, seed=2, cuts=((10_000_000, 20_000_000),),
                     tx_buffer_bytes=1000)
    data = pattern(1000)
    got, line = send_all(cfg, data)
    survivors = data[:100] + data[200:]  # bytes 100..199 were on the wire during the cut
    assert len(got) == len(survivors) and line.bytes_cut == 100
    assert line.bits_flipped == sum((a ^ b).bit_count() for a, b in zip(survivors, got, strict=True)) > 0
    assert line.bytes_corrupted == sum(a != b for a, b in zip(survivors, got, strict=True))


def test_overflow_beyond_the_tx_buffer_is_refused_and_counted() -> None:
    cfg = LineConfig(baud=100_000, tx_buffer_bytes=100)
    line = EmulatedLine(cfg)
    assert line.write(0, bytes(150)) == 100
    assert line.overflow_bytes == 50
    assert line.queued_bytes(0) == 100
    assert line.write(0, b"x") == 0
    assert line.overflow_bytes == 51
    t = 3 * 100_000  # three bytes sent
    assert line.free_bytes(t) == 3
    assert line.next_transmit_end_ns(t) == 400_000
    assert line.write(t, bytes(5)) == 3
    assert line.overflow_bytes == 53
    assert line.read(10**9) == bytes(103)
    assert line.next_transmit_end_ns(10**9) is None


# ---- determinism -------------------------------------------------------------------------------
NOISY = LineConfig(bit_error_rate=0.01, drop_rate=0.01, tx_buffer_bytes=20_000, seed=42)


def test_same_seed_same_bytes_different_seed_different_corruption() -> None:
    data = pattern(20_000)
    one, l1 = send_all(NOISY, data)
    two, l2 = send_all(NOISY, data)
    assert one == two and l1.counters() == l2.counters()
    other, _ = send_all(LineConfig(bit_error_rate=0.01, drop_rate=0.01, tx_buffer_bytes=20_000, seed=43),
                        data)
    assert other != one


@settings(max_examples=30, deadline=None)
@given(data=st.binary(min_size=1, max_size=2000),
       cuts=st.lists(st.integers(1, 1999), max_size=10),
       gaps=st.lists(st.integers(0, 2_000_000), min_size=1, max_size=10),
       seed=st.integers(0, 1000))
def test_what_arrives_does_not_depend_on_how_writes_and_reads_were_chunked(
        data: bytes, cuts: list[int], gaps: list[int], seed: int) -> None:
    cfg = LineConfig(bit_error_rate=0.02, drop_rate=0.03, seed=seed, tx_buffer_bytes=4096)
    whole, ref = send_all(cfg, data)
    line = EmulatedLine(cfg)
    bounds = [0, *sorted({c for c in cuts if c < len(data)}), len(data)]
    got = b""
    t = 0
    for k, (lo, hi) in enumerate(itertools.pairwise(bounds)):
        t += gaps[k % len(gaps)]
        got += line.read(t)
        assert line.write(t, data[lo:hi]) == hi - lo
    got += line.read(line.busy_until_ns())
    assert got == whole
    assert line.counters() == ref.counters()


def test_link_directions_are_independent_and_differently_corrupted() -> None:
    cfg = LineConfig(bit_error_rate=0.05, tx_buffer_bytes=5000, seed=1)
    link = EmulatedLink(cfg)
    data = bytes(5000)
    link.a_to_b.write(0, data)
    link.b_to_a.write(1_000_000, data)
    assert link.next_delivery_ns() == link.a_to_b.next_delivery_ns() == 86_805
    end = 10**10
    ab, ba = link.a_to_b.read(end), link.b_to_a.read(end)
    assert len(ab) == len(ba) == 5000
    assert ab != ba  # one config, but each direction has its own error stream
    counters = link.counters()
    assert counters["a_to_b"]["bits_flipped"] > 0 and counters["b_to_a"]["bits_flipped"] > 0
    solo = EmulatedLine(cfg, label="a->b")  # a direction is just a labelled line
    solo.write(0, data)
    assert solo.read(end) == ab


def test_two_configs_one_per_direction() -> None:
    link = EmulatedLink(LineConfig(baud=9600), LineConfig(baud=115200, latency_ns=7))
    assert link.a_to_b.config.baud == 9600
    assert link.b_to_a.config.latency_ns == 7
    assert link.next_delivery_ns() is None


# ---- validation --------------------------------------------------------------------------------
@pytest.mark.parametrize(("field", "value"), [
    ("baud", 0), ("baud", -9600), ("baud", 115200.0), ("baud", True),
    ("data_bits", 9), ("data_bits", 4), ("stop_bits", 3), ("parity", "N"),
    ("latency_ns", -1), ("latency_ns", 0.5),
    ("bit_error_rate", -0.1), ("bit_error_rate", 1.5), ("bit_error_rate", float("nan")),
    ("drop_rate", 2), ("drop_rate", "0.1"),
    ("tx_buffer_bytes", 0), ("seed", 1.5), ("cuts", 5),
])
def test_config_errors_name_the_field_and_the_bad_value(field: str, value: object) -> None:
    with pytest.raises(LinkConfigError) as info:
        LineConfig(**{field: value})  # type: ignore[arg-type]
    message = str(info.value)
    assert f"LineConfig.{field}" in message and repr(value) in message and "expected" in message
    assert info.value.field == field
    assert isinstance(info.value, ValueError) and isinstance(info.value, LinkError)


@pytest.mark.parametrize("cut", [(5, 5), (10, 5), (-1, 5), (1, 2, 3), (1.0, 2)])
def test_a_bad_cut_window_is_named_by_its_index(cut: tuple[int, ...]) -> None:
    with pytest.raises(LinkConfigError, match=r"LineConfig\.cuts\[1\]"):
        LineConfig(cuts=((0, 1), cut))  # type: ignore[arg-type]


def test_time_going_backwards_is_refused_with_expected_and_got() -> None:
    line = EmulatedLine(label="a->b")
    line.write(1_000, b"x")
    with pytest.raises(LinkTimeError, match="a->b: write time went backwards: "
                                            r"expected now_ns >= 1000, got 999$"):
        line.write(999, b"y")
    with pytest.raises(LinkTimeError, match=r"a->b: sender query time went backwards: .* got 999"):
        line.queued_bytes(999)
    line.read(5_000)
    with pytest.raises(LinkTimeError, match="a->b: read time went backwards: "
                                            r"expected now_ns >= 5000, got 4999$"):
        line.read(4_999)


def test_the_reader_and_the_writer_keep_their_own_clocks() -> None:
    """Lockstep order: the reader may look at the line before or after the writer's time."""
    cfg = LineConfig(baud=100_000)
    line = EmulatedLine(cfg)
    line.write(1_000_000, b"ab")  # lands 1.1 and 1.2 ms
    assert line.read(500_000) == b""  # reader behind the writer: fine
    assert line.read(1_150_000) == b"a"
    line.write(1_100_000, b"c")  # writer behind the reader, but queued: lands 1.3 ms
    assert line.read(1_300_000) == b"bc"
    line.write(1_250_000, b"d")  # idle since 1.2 ms: lands 1.35 ms, after the last read
    assert line.read(2_000_000) == b"d"


def test_a_write_that_would_land_before_the_last_read_is_refused() -> None:
    line = EmulatedLine(LineConfig(baud=100_000), label="up")
    line.read(1_000_000)
    with pytest.raises(LinkTimeError, match=r"up: write at 800000 ns: expected its first byte to land "
                                            r"after the last read \(1000000 ns\), got 900000 ns"):
        line.write(800_000, b"x")
    assert line.bytes_written == line.overflow_bytes == 0
    assert line.write(900_001, b"x") == 1  # lands 1_000_001: after the read, accepted
