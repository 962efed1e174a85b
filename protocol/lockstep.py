"""The full posture loop over the emulated serial line, in virtual time: LLC session, HLC
session and the two directions of the line stepped together, byte-exact.

Timeline of PWM period p (N ticks of `tick_ns`; t0 = p · N · tick_ns):
- t0: the LLC's period boundary. It takes every command frame delivered by t0, steps its
  session, and writes what the session returns (answers, HELLO, status) to the uplink.
- t_send = t0 + (last sampling tick of the frame + 1) · tick_ns: the frame's last channel has
  been sampled; the LLC writes the sensor frame straight to the uplink (it waits only behind
  bytes already on the wire, never behind lower-priority work).
- t_arrive: the sensor frame's last byte reaches the HLC. The HLC decodes it; the latency
  figure is t_arrive − (t_send − tick_ns) plus the measured wall-clock cost of decoding.
- t_arrive + hlc_compute_ns: the HLC steps its session and writes its commands (foot forces and
  set-points, the posture loop) to the downlink.

A sensor frame lost on the line (bit errors) is simply not delivered; the HLC steps at the time
it would have arrived. Both sessions and the emulator are deterministic: same config, seed and
error rate, same bytes.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from config.schema import Robot3Config
from config.slots import build_slot_plan
from protocol import catalog as cat
from protocol.codec import FrameDecoder, encode
from protocol.emulator import EmulatedLine, LineConfig
from protocol.session import HlcSession, Identity, LinkCounters, LlcSession, StateMessage, TxnMessage

Commands = Callable[[int, cat.SensorFrame | None], list[StateMessage]]


def bit_error_rate(byte_error_rate: float, bits: int = 8) -> float:
    """The per-bit error rate at which `byte_error_rate` of the data bytes are hit."""
    return 1.0 - float((1.0 - byte_error_rate) ** (1.0 / bits))


def accept_all(message: TxnMessage) -> cat.TxnResult:
    """A transaction handler that accepts everything (the LLC's real one comes with issue 6)."""
    return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)


def posture_commands(period: int, sensor: cat.SensorFrame | None) -> list[StateMessage]:
    """What the posture loop sends every period: six feet's forces and every joint's set-point."""
    f = float(period % 50)
    forces = tuple(f + i for i in range(3 * cat.FEET))
    setpoints = tuple((period * 7 + 131 * j) % 4096 for j in range(cat.JOINTS))
    return [cat.FootForces(force=forces), cat.JointSetpoints(position=setpoints)]


@dataclass
class PostureLoopResult:
    periods: int
    uplink_bytes: int
    downlink_bytes: int
    capacity_bytes: int  # what one direction can carry in the run
    latencies_ns: list[int] = field(repr=False)  # sample tick -> decoded at the HLC
    wire_latencies_ns: list[int] = field(repr=False)  # the same without the decode cost
    sensor_frames_sent: int
    sensor_frames_delivered: int
    llc: LinkCounters
    hlc: LinkCounters
    llc_decoder: dict[str, int]
    hlc_decoder: dict[str, int]
    decode_ns_median: float

    @property
    def uplink_utilisation(self) -> float:
        return self.uplink_bytes / self.capacity_bytes

    @property
    def downlink_utilisation(self) -> float:
        return self.downlink_bytes / self.capacity_bytes

    def _percentile_ms(self, q: float) -> float | None:
        if not self.latencies_ns:
            return None
        ordered = sorted(self.latencies_ns)
        return ordered[min(len(ordered) - 1, int(q * len(ordered)))] / 1e6

    @property
    def latency_p50_ms(self) -> float | None:
        return self._percentile_ms(0.5)

    @property
    def latency_p99_ms(self) -> float | None:
        return self._percentile_ms(0.99)

    @property
    def latency_max_ms(self) -> float | None:
        return self._percentile_ms(1.0)

    @property
    def delivered_fraction(self) -> float:
        return self.sensor_frames_delivered / max(1, self.sensor_frames_sent)


def _decoder_counts(decoder: FrameDecoder) -> dict[str, int]:
    return decoder.counters()


def run_posture_loop(
    cfg: Robot3Config, seconds: float, bit_error_rate: float = 0.0, seed: int = 1,
    hlc_compute_ns: int = 300_000, commands: Commands = posture_commands,
) -> PostureLoopResult:
    """Run the loop for `seconds` of virtual time; see the module docstring for the timeline."""
    tick_ns = 1_000_000_000 // cfg.llc.tick_hz
    n = cfg.llc.ticks_per_period
    period_ns = n * tick_ns
    plan = build_slot_plan(cfg)
    last_sample = max(t for t, chans in enumerate(plan.slot_channels) if chans)
    line = LineConfig(baud=cfg.link.baud, bit_error_rate=bit_error_rate, seed=seed)
    up = EmulatedLine(line, label="uplink")
    down = EmulatedLine(LineConfig(baud=cfg.link.baud, bit_error_rate=bit_error_rate, seed=seed + 1),
                        label="downlink")
    llc = LlcSession(cfg.link, Identity.from_config(cfg, 0x11C), accept_all)
    hlc = HlcSession(cfg.link, Identity.from_config(cfg, 0x41C))
    repair = cfg.link.repair_single_bit
    llc_rx, hlc_rx = FrameDecoder(repair), FrameDecoder(repair)
    periods = max(1, round(seconds * cfg.llc.pwm_hz))
    latencies: list[int] = []
    wire_latencies: list[int] = []  # the line alone: deterministic, for tests
    decode_costs: list[int] = []
    up_bytes = down_bytes = sent = delivered = 0
    # Counts like a robot at rest: near mid-scale, moving a little (an all-zero frame would be
    # mostly COBS code bytes, which no real sensor frame is).
    base = [1500 + 37 * c for c in range(cat.CHANNELS)]
    pending_hlc_out = b""
    for p in range(periods):
        t0 = p * period_ns
        received = llc_rx.feed_messages(down.read(t0))
        out = b"".join(o.wire() for o in llc.step(p, received))
        if p % cfg.link.status_periods == 0 and not llc.safe:
            seq, credit, ack = llc.header()
            out += encode(_status(p * n, llc.counters, llc_rx, int(llc.state)), seq, credit, ack)
        if out:
            up_bytes += up.write(t0, out)
        t_send = t0 + (last_sample + 1) * tick_ns
        seq, credit, ack = llc.header()
        counts = tuple(b + (p * 13 + 7 * c) % 64 for c, b in enumerate(base))
        sensor = encode(cat.SensorFrame(tick=(p * n) & 0xFFFFFFFF, counts=counts), seq, credit, ack)
        up_bytes += up.write(t_send, sensor)
        sent += 1
        t_arrive = up.busy_until_ns() + line.latency_ns
        start = time.perf_counter_ns()
        got = hlc_rx.feed_messages(up.read(t_arrive))
        cost = time.perf_counter_ns() - start
        latest = None
        for _, message in got:
            if isinstance(message, cat.SensorFrame) and message.tick == (p * n) & 0xFFFFFFFF:
                latest = message
        if latest is not None:
            delivered += 1
            decode_costs.append(cost)
            wire_latencies.append(t_arrive - (t_send - tick_ns))
            latencies.append(wire_latencies[-1] + cost)
        if hlc.state == hlc.state.RUNNING:
            for message in commands(p, latest):
                hlc.set_state(message)
        pending_hlc_out = b"".join(o.wire() for o in hlc.step(p, got))
        if pending_hlc_out:
            down_bytes += down.write(t_arrive + hlc_compute_ns, pending_hlc_out)
    capacity = periods * period_ns * cfg.link.baud // (line.bits_per_byte * 1_000_000_000)
    return PostureLoopResult(
        periods=periods, uplink_bytes=up_bytes, downlink_bytes=down_bytes, capacity_bytes=capacity,
        latencies_ns=latencies, wire_latencies_ns=wire_latencies, sensor_frames_sent=sent,
        sensor_frames_delivered=delivered,
        llc=llc.counters, hlc=hlc.counters, llc_decoder=_decoder_counts(llc_rx),
        hlc_decoder=_decoder_counts(hlc_rx),
        decode_ns_median=statistics.median(decode_costs) if decode_costs else 0.0,
    )


def _status(tick: int, counters: LinkCounters, rx: FrameDecoder, state: int) -> cat.LlcStatus:
    return cat.LlcStatus(
        tick=tick, overruns=0, late_max_us=0, late_p99_us=0.0, frames_good=counters.frames_in & 0xFFFFFFFF,
        crc_failures=rx.crc_failures & 0xFFFFFFFF, bytes_discarded=rx.bytes_discarded & 0xFFFFFFFF,
        seq_gaps=counters.seq_gaps & 0xFFFFFFFF, credit_stalls=0,
        retransmissions=counters.txn_duplicates & 0xFFFFFFFF, faults=0, state=state,
    )
