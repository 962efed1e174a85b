"""`robot3 bench protocol`: the link's figures, all measured in one run.

- wire sizes of the sensor and foot-force frames (framing and CRC included);
- each direction's utilisation and the sensor-frame latency of the full posture loop through
  the emulated 115200 bps line (`timeline.posture_loop`: the one timeline, virtual time, byte-exact);
- decode throughput of sensor frames from a byte stream, beside pymavlink's parser on MAVLink
  v2 frames of nearly the same payload (DATA64: 66 payload bytes against our 67), same run;
- a long seeded fuzz run through the decoder: nothing raises, every bad frame is counted.
"""

from __future__ import annotations

import random
import statistics
import time
from dataclasses import replace
from typing import Any

from config import Robot3Config
from protocol import catalog as cat
from protocol.codec import FrameDecoder, encode, measure_decode_rate, wire_size
from timeline.posture_loop import bit_error_rate, run_posture_loop

MAVLINK_PAYLOAD = 66  # DATA64: type u8, len u8, data[64]


def mavlink_decode_rate(frames: int = 20_000, repeats: int = 3) -> dict[str, Any]:
    """pymavlink's parser (with its C CRC) on a stream of MAVLink v2 DATA64 frames."""
    try:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink
    except ImportError as exc:  # optional: the figure is then reported missing, with why
        return {"pymavlink_decode_frames_per_s": None, "pymavlink_missing": str(exc)}
    packer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = random.Random(1)
    stream = b"".join(
        mavlink.MAVLink_data64_message(type=1, len=64, data=bytes(rng.randrange(1, 256) for _ in range(64)))
        .pack(packer)
        for _ in range(frames)
    )
    rates = []
    for _ in range(repeats):
        parser = mavlink.MAVLink(None)
        start = time.perf_counter()
        parsed = parser.parse_buffer(stream)
        elapsed = time.perf_counter() - start
        if parsed is None or len(parsed) != frames:
            raise RuntimeError(f"pymavlink parsed {0 if parsed is None else len(parsed)} of {frames} frames")
        rates.append(frames / elapsed)
    return {
        "pymavlink_decode_frames_per_s": statistics.median(rates),
        "pymavlink_frame_wire_bytes": len(stream) // frames,
        "pymavlink_payload_bytes": MAVLINK_PAYLOAD,
    }


def fuzz_decoder(seed: int = 1, frames: int = 20_000) -> dict[str, Any]:
    """Good sensor frames with random corruption between and inside them: the decoder must
    never raise, and must recover every frame the corruption did not touch."""
    rng = random.Random(seed)
    decoder = FrameDecoder()
    corruptions = 0
    untouched: set[int] = set()
    chunks: list[bytes] = []
    for i in range(frames):
        counts = tuple(rng.randrange(4096) for _ in range(cat.CHANNELS))
        frame = bytearray(encode(cat.SensorFrame(tick=i, counts=counts), seq=i & 0xFF))
        r = rng.random()
        if r < 0.05:  # a flipped bit somewhere in the frame
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            corruptions += 1
        elif r < 0.07:  # truncated
            frame = frame[: rng.randrange(len(frame))]
            corruptions += 1
        else:
            untouched.add(i)
        chunks.append(bytes(frame))
        if rng.random() < 0.03:  # garbage between frames
            chunks.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
            corruptions += 1
    stream = b"".join(chunks)
    decoded: set[int] = set()
    for start in range(0, len(stream), 997):  # odd-sized reads, as from a serial port
        for _, message in decoder.feed_messages(stream[start:start + 997]):
            if isinstance(message, cat.SensorFrame):
                decoded.add(message.tick)
    lost = len(untouched - decoded)
    return {
        "fuzz_frames_sent": frames,
        "fuzz_corruptions": corruptions,
        "fuzz_frames_decoded": len(decoded),
        "fuzz_untouched_frames_lost": lost,  # the COBS bound: at most one per corruption
        "fuzz_lost_per_corruption": lost / max(1, corruptions),
        "fuzz_crc_failures": decoder.crc_failures,
        "fuzz_bytes_discarded": decoder.bytes_discarded,
    }


def bench_protocol(cfg: Robot3Config, seconds: float, repeats: int) -> dict[str, Any]:
    loop = run_posture_loop(cfg, seconds)
    ours = statistics.median(measure_decode_rate() for _ in range(repeats))
    mav = mavlink_decode_rate(repeats=repeats)
    figures: dict[str, Any] = {
        "sensor_frame_wire_bytes": wire_size(cat.SensorFrame(tick=0, counts=(0,) * cat.CHANNELS)),
        "force_frame_wire_bytes": wire_size(cat.FootForces(force=(0.0,) * (3 * cat.FEET))),
        "uplink_utilisation": loop.uplink_utilisation,
        "downlink_utilisation": loop.downlink_utilisation,
        "latency_p50_ms": loop.latency_p50_ms,
        "latency_p99_ms": loop.latency_p99_ms,
        "latency_max_ms": loop.latency_max_ms,
        # sample to the tick that took a command computed from it, as `robot3 sim` reports it
        "loop_latency_p50_ms": loop.loop_latency["loop_latency_p50_ms"],
        "loop_latency_p99_ms": loop.loop_latency["loop_latency_p99_ms"],
        "workload": "the posture loop's traffic (PostureLoad: foot forces + set-points every period) between "
                    "the LLC and HLC nodes on the one timeline, emulated 115200 bps line, the HLC writing "
                    "0.3 ms after its frame (timeline.posture_loop)",
        "sensor_frames_sent": loop.sensor_frames_sent,
        "sensor_frames_delivered": loop.sensor_frames_delivered,
        "decode_frames_per_s": ours,
        **mav,
        "baud": cfg.link.baud,
        "pwm_hz": cfg.llc.pwm_hz,
        "simulated_seconds": seconds,
    }
    figures.update(fuzz_decoder())
    figures.update(noisy_line(cfg))
    return figures


def noisy_line(cfg: Robot3Config, seconds: float = 60.0) -> dict[str, Any]:
    """The posture loop at a byte error rate of 1e-3, with and without one-bit repair."""
    ber = bit_error_rate(1e-3)
    repaired = run_posture_loop(cfg, seconds, bit_error_rate=ber, seed=7)
    plain = run_posture_loop(replace(cfg, link=replace(cfg.link, repair_single_bit=False)), seconds,
                             bit_error_rate=ber, seed=7)
    return {
        "byte_error_1e3_delivered": repaired.delivered_fraction,
        "byte_error_1e3_delivered_without_repair": plain.delivered_fraction,
        "byte_error_1e3_frames_repaired": repaired.hlc_decoder["frames_repaired"],
        "byte_error_1e3_watchdog_trips": repaired.llc.link_lost,
        "byte_error_1e3_hlc_link_lost": repaired.hlc.link_lost,
    }
