"""The posture loop's traffic over the emulated line (`robot3 bench protocol`), on the one timeline.

The LLC (its link shell, node and tick loop on `RestingCounts`: the link's figures need no
plant, only sensor frames with a real frame's bytes) and the HLC (its shell and node) run by
`timeline.driver.Timeline`, as in the lockstep simulator; the HLC's scenario is `PostureLoad`:
six feet's forces and every joint's set-point every period — the posture loop's downlink
without its controller's cost. `hlc_compute_ns` stands for that cost: the HLC writes that
long after its sensor frame arrived.

Figures: each direction's bytes against its capacity, each delivered sensor frame's latency
from its last sample to its arrival at the HLC (the line alone: virtual time), and the loop
latency the LLC measured (sample to the tick that took a command computed from it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from config.schema import Robot3Config
from hal.null import NullHal
from hlc.daemon import HlcDaemon
from hlc.scenarios import Command
from llc.clock import VirtualClock, VirtualTime
from llc.core import LlcCore
from llc.daemon import LlcLink
from llc.rtclock import RealTimeClock
from protocol import catalog as cat
from protocol.emulator import EmulatedLine, LineConfig
from protocol.session import LOCKSTEP_HLC_SESSION_ID, LOCKSTEP_LLC_SESSION_ID, HlcSession, LinkCounters
from timeline.driver import EmulatedSchedule, Timeline
from timeline.line_ends import LineEnd


def posture_commands(period: int) -> list[Command]:
    """The posture loop's traffic, without its controller: six feet's forces and every
    joint's set-point, changing every period (the load pattern of the link's figures)."""
    f = float(period % 50)
    forces = tuple(f + i for i in range(3 * cat.FEET))
    setpoints = tuple((period * 7 + 131 * j) % 4096 for j in range(cat.JOINTS))
    return [cat.FootForces(force=forces), cat.JointSetpoints(position=setpoints)]


class PostureLoad:
    """`posture_commands` every period and nothing else (no ENABLE: the joints stay disabled,
    no valve moves): the downlink of the posture loop, for `robot3 bench protocol`."""

    name = "posture-load"

    def on_session(self, session: HlcSession) -> None:
        pass

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        return posture_commands(period)


class RestingCounts(NullHal):
    """No plant; every channel reads a robot at rest: near mid-scale, each a little different
    and moving a little. (The `null` HAL's exact mid-scale, 0x800, makes every other byte of a
    sensor frame zero, so COBS turns it into code bytes — a frame no robot sends, and one that a
    flipped bit damages far worse than a real one.)"""

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        period = tick // 100
        for ch in channels:
            out[ch] = 1500 + 37 * ch + (period * 13 + 7 * ch) % 64


def bit_error_rate(byte_error_rate: float, bits: int = 8) -> float:
    """The per-bit error rate at which `byte_error_rate` of the data bytes are hit."""
    return 1.0 - float((1.0 - byte_error_rate) ** (1.0 / bits))


@dataclass
class PostureLoopResult:
    periods: int
    uplink_bytes: int
    downlink_bytes: int
    capacity_bytes: int  # what one direction can carry in the run
    wire_latencies_ns: list[int] = field(repr=False)  # last sample -> sensor frame at the HLC
    sensor_frames_sent: int
    sensor_frames_delivered: int
    llc: LinkCounters
    hlc: LinkCounters
    llc_decoder: dict[str, int]
    hlc_decoder: dict[str, int]
    loop_latency: dict[str, Any]  # the LLC's measurement (`llc.loop_latency`)

    @property
    def uplink_utilisation(self) -> float:
        return self.uplink_bytes / self.capacity_bytes

    @property
    def downlink_utilisation(self) -> float:
        return self.downlink_bytes / self.capacity_bytes

    def _percentile_ms(self, q: float) -> float | None:
        if not self.wire_latencies_ns:
            return None
        ordered = sorted(self.wire_latencies_ns)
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


def run_posture_loop(cfg: Robot3Config, seconds: float, bit_error_rate: float = 0.0, seed: int = 1,
                     hlc_compute_ns: int = 300_000) -> PostureLoopResult:
    """Run the loop for `seconds` of virtual time (the module docstring says how)."""
    vt = VirtualTime()
    baud = cfg.link.baud
    up = EmulatedLine(LineConfig(baud=baud, bit_error_rate=bit_error_rate, seed=seed), label="uplink")
    down = EmulatedLine(LineConfig(baud=baud, bit_error_rate=bit_error_rate, seed=seed + 1), label="downlink")
    clock = VirtualClock(cfg.llc.tick_hz)
    hal = RestingCounts.from_config(cfg)
    core = LlcCore.build(cfg, hal, clock)
    llc = LlcLink(cfg, LineEnd("llc", up, down, vt), core, RealTimeClock(cfg.llc.tick_hz),
                  session_id=LOCKSTEP_LLC_SESSION_ID, time_ns=vt)
    hlc = HlcDaemon(cfg, LineEnd("hlc", down, up, vt), PostureLoad(), session_id=LOCKSTEP_HLC_SESSION_ID,
                    time_ns=vt)
    n = cfg.llc.ticks_per_period
    tick_ns = 1_000_000_000 // cfg.llc.tick_hz
    timeline = Timeline(vt, EmulatedSchedule(up, down, vt, n, tick_ns, hlc_delay_ns=hlc_compute_ns),
                        llc=llc, loop=core.loop, hlc=hlc)
    periods = max(1, round(seconds * cfg.llc.pwm_hz))
    hal.open(clock)
    try:
        clock.start()
        for p in range(periods):
            timeline.run_period(p)
    finally:
        hal.close()
    # arrival minus first tick, as the HLC records it, less the sampling slot
    sampled = core.sensor_slot * tick_ns
    wire = [int(offset) - sampled for offset in hlc.sensors.offsets_ns.values()]
    line_bits = LineConfig(baud=cfg.link.baud).bits_per_byte
    capacity = periods * n * tick_ns * cfg.link.baud // (line_bits * 1_000_000_000)
    return PostureLoopResult(
        periods=periods, uplink_bytes=up.bytes_written, downlink_bytes=down.bytes_written,
        capacity_bytes=capacity, wire_latencies_ns=wire, sensor_frames_sent=llc.node.sensor_frames_sent,
        sensor_frames_delivered=hlc.sensors.received, llc=llc.session.counters, hlc=hlc.session.counters,
        llc_decoder=llc.receiver.counters(), hlc_decoder=hlc.receiver.counters(),
        loop_latency=llc.node.latency.summary(),
    )
