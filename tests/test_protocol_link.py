"""The posture loop over the emulated 115200 bps line (timeline/posture_loop.py) and one-bit
repair (protocol/repair.py): the link figures that follow from the wire format, and the loop
under a byte error rate of 1e-3."""

from __future__ import annotations

import json
import random

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from config import load_config
from protocol import catalog as cat
from protocol.codec import FrameDecoder, encode
from protocol.repair import _competing_framing, syndromes
from timeline.posture_loop import bit_error_rate, run_posture_loop
from tools.cli import main

BYTE_NS = 10 * 1_000_000_000 / 115_200  # 8N1
# a sensor frame on the wire: header 3 + tick 4 + 44 u12 counts 66 + CRC 2, one COBS byte, the delimiter
SENSOR_WIRE = 3 + 4 + 66 + 2 + 1 + 1


def sensor(i: int, rng: random.Random) -> bytes:
    counts = tuple(rng.randrange(4096) for _ in range(cat.CHANNELS))
    return encode(cat.SensorFrame(tick=i, counts=counts), i & 0xFF, 5, 3)


def test_every_body_bit_has_its_own_syndrome_unlike_any_crc_bit() -> None:
    for length in (8, 70, 203):
        table = syndromes(length)
        assert len(table) == 8 * length
        assert all(s & (s - 1) for s in table)  # never one bit: those are errors in the CRC


def test_every_one_bit_error_in_a_data_byte_is_repaired_and_none_is_miscorrected() -> None:
    """Repaired unless a competing explanation of two wire bits exists (protocol/repair.py
    refuses those: a flipped code byte plus a data bit); never a wrong frame."""
    rng = random.Random(5)
    repairable = refused = 0
    for i in range(5):
        frame = sensor(i, rng)
        chunk = frame[:-1]
        code_positions = set()
        p = 0
        while p < len(chunk):  # walk the COBS code chain
            code_positions.add(p)
            p += chunk[p]
        for pos in range(len(chunk)):
            for bit in range(8):
                bad = bytearray(frame)
                bad[pos] ^= 1 << bit
                got = FrameDecoder(repair=True).feed_messages(bytes(bad))
                ticks = [m.tick for _, m in got if isinstance(m, cat.SensorFrame)]
                assert all(t == i for t in ticks), "a wrong frame was accepted"
                if pos not in code_positions and bad[pos] != 0:
                    repairable += 1
                    if ticks != [i]:
                        refused += 1
                        assert _competing_framing(bytes(bad[:-1])), f"data byte {pos} bit {bit} not repaired"
    assert repairable > 2000 and refused < 0.05 * repairable


def test_without_repair_a_one_bit_error_is_a_crc_failure() -> None:
    bad = bytearray(sensor(0, random.Random(1)))
    bad[20] ^= 0x10
    decoder = FrameDecoder()
    assert decoder.feed_messages(bytes(bad)) == [] and decoder.crc_failures == 1


@settings(max_examples=600, deadline=None)
@given(st.integers(0, 72), st.integers(0, 7), st.integers(0, 72), st.integers(0, 7), st.integers(0, 1000))
@example(47, 4, 0, 1, 1)  # the first code byte and a payload bit: once miscorrected
def test_two_bit_errors_are_never_miscorrected(p1: int, b1: int, p2: int, b2: int, seed: int) -> None:
    frame = sensor(seed, random.Random(seed))
    bad = bytearray(frame)
    bad[p1] ^= 1 << b1
    bad[p2] ^= 1 << b2
    got = FrameDecoder(repair=True).feed_messages(bytes(bad))
    if bytes(bad) != frame:
        assert all(m == FrameDecoder().feed_messages(frame)[0][1] for _, m in got)


def test_the_posture_loop_fits_the_line_with_the_figures_the_format_implies() -> None:
    cfg = load_config()
    result = run_posture_loop(cfg, seconds=5.0)
    assert result.sensor_frames_delivered == result.sensor_frames_sent == 400
    capacity = 5.0 * 115_200 / 10
    assert result.capacity_bytes == int(capacity)
    # uplink: a SENSOR_WIRE-byte sensor frame every period; a 52-byte LLC_STATUS every 8th once in a
    # session (49 of 50); the LLC's 12-byte "no session" HEARTBEAT at period 0; its 31-byte HELLO
    assert result.uplink_bytes == 400 * SENSOR_WIRE + 49 * 52 + 12 + 31
    # downlink: the HLC's HELLO (its step for frame 0; it lands in period 1, where the LLC takes
    # it as it arrives and answers at once); its step for frame 1 reads that answer and opens
    # the session with a 12-byte HEARTBEAT at once (nothing computed in that step); from frame
    # 2 on FOOT_FORCES + JOINT_SETPOINTS (43 + 43) every period
    assert result.downlink_bytes == 31 + 12 + 398 * 86
    assert result.uplink_utilisation <= 0.60 and result.downlink_utilisation <= 0.60
    # latency on the wire: the tick after the last sample, then SENSOR_WIRE bytes at 86.8 us
    wire = sorted(result.wire_latencies_ns)
    assert wire[0] >= SENSOR_WIRE * BYTE_NS
    assert wire[int(0.99 * len(wire))] <= 125_000 + SENSOR_WIRE * BYTE_NS + 1
    assert result.llc.link_lost == result.hlc.link_lost == 0
    assert result.llc.handshakes == result.hlc.handshakes == 1
    # each command computed from the frame of the period before the LLC took it: sample, 77
    # bytes up, the HLC's 0.3 ms, 86 bytes down, then the next tick
    assert result.loop_latency["command_ages"] == {"1": 397}
    up_and_down = (SENSOR_WIRE + 86) * BYTE_NS
    assert result.loop_latency["loop_latency_p99_ms"] <= (up_and_down + 300_000 + 2 * 125_000) / 1e6


def test_at_a_byte_error_rate_of_1e3_the_loop_keeps_running() -> None:
    cfg = load_config()
    result = run_posture_loop(cfg, seconds=60.0, bit_error_rate=bit_error_rate(1e-3), seed=7)
    assert result.delivered_fraction >= 0.95
    assert result.llc.link_lost == 0, "the watchdog fired"
    assert result.hlc.link_lost == 0
    assert result.hlc_decoder["frames_repaired"] > 0 and result.hlc_decoder["crc_failures"] > 0


def test_the_same_seed_gives_the_same_run() -> None:
    cfg = load_config()
    a = run_posture_loop(cfg, 2.0, bit_error_rate=1e-3, seed=3)
    b = run_posture_loop(cfg, 2.0, bit_error_rate=1e-3, seed=3)
    assert a.wire_latencies_ns == b.wire_latencies_ns and a.hlc_decoder == b.hlc_decoder


def test_bench_protocol_prints_the_contract_keys(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "protocol", "--json", "--repeats", "1"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["sensor_frame_wire_bytes"] == SENSOR_WIRE and report["force_frame_wire_bytes"] == 43
    for key in ("uplink_utilisation", "downlink_utilisation"):  # share of the 115200 bps line
        assert isinstance(report[key], float) and 0.0 < report[key] <= 1.0, key
    # a sensor frame takes its own wire time (SENSOR_WIRE bytes of 86.8 us) to arrive, at the least
    sensor_wire_ms = SENSOR_WIRE * 10 / 115200 * 1e3
    assert sensor_wire_ms <= report["latency_p50_ms"] <= report["latency_p99_ms"]
    assert report["fuzz_untouched_frames_lost"] <= report["fuzz_corruptions"]


def test_recent_values_keeps_the_newest_and_draws_its_figures_from_them() -> None:
    from protocol.recent import RecentValues

    ring = RecentValues(4)
    assert len(ring) == 0 and ring.percentile(0.5) is None and ring.max() is None
    for v in (5, 1, 9, 3, 7, 2):  # the first two are pushed out
        ring.append(v)
    assert len(ring) == 4 and sorted(ring.values().tolist()) == [2, 3, 7, 9]
    assert ring.min() == 2 and ring.max() == 9
    assert ring.percentile(0.0) == 2 and ring.percentile(0.5) == 7 and ring.percentile(1.0) == 9
    with pytest.raises(ValueError, match="capacity"):
        RecentValues(0)
