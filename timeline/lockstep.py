"""`robot3 sim --speed max|FACTOR`: LLC, HLC, link emulator and plant in lockstep, one process.

The daemons' own shells and nodes — the LLC's `LlcLink` and `LlcNode` over its real-time core
(`llc.core.LlcCore`: law, scheduler, tap, tick loop), the HLC's `HlcDaemon` and `HlcNode` —
joined by the emulated 115200 bps line (`protocol.emulator`) on one virtual clock and run by
the one period timeline (`timeline.driver`), so a run is deterministic (same config, scenario
and seeds: the same bytes on the wire and the same valve edges) and runs as fast as the work
allows. The daemons at real-time speed run the same nodes on the wall clock.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from config.schema import Robot3Config
from hal import Hal, create_hal
from hlc.daemon import HlcDaemon
from hlc.scenarios import Scenario
from llc.clock import StallingVirtualClock, VirtualClock, VirtualTime
from llc.core import LlcCore
from llc.daemon import LlcLink, open_llc_log
from llc.frames import FrameRecord
from llc.rtclock import RealTimeClock
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from mcaplog.handoff import LogSink
from mcaplog.recorders import HlcRecorder, make_sink
from protocol.emulator import EmulatedLine, LineConfig
from protocol.session import LOCKSTEP_HLC_SESSION_ID as HLC_SESSION_ID
from protocol.session import LOCKSTEP_LLC_SESSION_ID as LLC_SESSION_ID
from timeline.driver import EmulatedSchedule, Timeline
from timeline.line_ends import LineEnd


@dataclass
class LockstepResult:
    ticks: int
    periods: int
    wall_s: float  # the periods, without writing the logs' summaries at the end (finish_s)
    llc: LlcLink
    hlc: HlcDaemon
    loop: TickLoop
    scheduler: TickScheduler
    valves_safe_at_end: bool
    hal: Hal
    sinks: list[LogSink] = field(default_factory=list)  # the log's, closed (llc, hlc, sim)
    finish_s: float = 0.0
    uplink: dict[str, int] = field(default_factory=dict)
    downlink: dict[str, int] = field(default_factory=dict)


def run_lockstep(cfg: Robot3Config, scenario: Scenario, duration_s: float,
                 consume: Callable[[FrameRecord], None], pace: Callable[[int], None] | None = None,
                 should_stop: Callable[[], bool] = lambda: False,
                 log_dir: str | Path | None = None, log_blocking: bool = True,
                 live_port: int | None = None,
                 observe: Callable[[int, Hal], None] | None = None,
                 closing_note: Callable[[], str] | None = None,
                 byte_error_rate: float = 0.0,
                 line_cuts: tuple[tuple[float, float], ...] = (),
                 stalls: dict[int, int] | None = None, pin_cpu: bool = True) -> LockstepResult:
    """Run `duration_s` of simulated time. `consume` gets every frame record (the tally);
    `pace(periods_done)` may sleep to hold a speed factor; `should_stop` ends the run at a
    period boundary (Ctrl-C). With `log_dir`, the run directory gets llc.mcap, hlc.mcap and
    (for the `sim` plant) sim.mcap, all on one clock: the wall time at the start plus the
    simulated time (the contract's rule), written by three writer processes that this loop
    waits for rather than drop a record (there is no deadline to keep here), unless
    `log_blocking` is False (`bench logger`: drops are then counted, as on the robot).
    `observe(period, hal)` runs after each period's HLC step (a scenario's judge reads the
    plant's truth there); `closing_note()`, with a log, is written to /hlc/events at the end.
    `byte_error_rate`: each byte on either line is corrupted with this probability (bit errors
    at the equivalent per-bit rate, seeded: the same run every time). `line_cuts`: (start, end)
    windows of simulated seconds in which both lines are dead (a pulled cable: the watchdog
    trips, the HLC loses the session and must recover when the line is back). `stalls`: {tick:
    ticks} at which the LLC's tick starts that many ticks late (a stall of its CPU, injected:
    the loop skips them as on the wall clock, `llc.runner`). `pin_cpu` (with a log or a live
    view): pin this loop to one CPU and its writers to the others, for the speed of one run on
    a machine of its own; False leaves the process where it is (`robot3 sweep`: its workers
    share the machine, and pinned ones would all pile onto the lowest CPU)."""
    if not 0.0 <= byte_error_rate < 1.0:
        raise ValueError(f"byte_error_rate must be 0..<1, got {byte_error_rate}")
    ber = 1.0 - (1.0 - byte_error_rate) ** (1.0 / 8.0)  # 8 data bits a byte
    vt = VirtualTime()
    time0 = time.time_ns()
    cuts = tuple((round(a * 1e9), round(b * 1e9)) for a, b in line_cuts)
    up = EmulatedLine(LineConfig(cfg.link.baud, bit_error_rate=ber, seed=1, cuts=cuts), label="uplink")
    down = EmulatedLine(LineConfig(cfg.link.baud, bit_error_rate=ber, seed=2, cuts=cuts), label="downlink")
    llc_end, hlc_end = LineEnd("llc", up, down, vt), LineEnd("hlc", down, up, vt)

    clock = StallingVirtualClock(cfg.llc.tick_hz, None, stalls) if stalls else VirtualClock(cfg.llc.tick_hz)
    hal = create_hal(cfg.llc.hal, cfg)
    core = LlcCore.build(cfg, hal, clock)
    law, scheduler, loop = core.law, core.scheduler, core.loop
    n = scheduler.n
    llc_log = hlc_rec = None
    pinned = None
    if log_dir is not None or live_port is not None:
        # this loop on one CPU, the three writers on the others: the kernel would otherwise wake
        # them on this loop's CPU and make it wait (a tenth of its time, measured)
        pinned = _pin_to_one_cpu() if pin_cpu else None  # (what it had, what it has now)
        writers = frozenset(pinned[0] - pinned[1]) if pinned is not None else None
        llc_log = open_llc_log(log_dir, cfg, hal, None, "simulated", time0, blocking=log_blocking,
                               writer_cpus=writers, live_port=live_port, curves=law.spring.curves)
        clock_meta = {"source": "simulated", "time0_ns": str(time0), "tick_hz": str(cfg.llc.tick_hz)}
        hlc_rec = HlcRecorder(make_sink(log_dir, "hlc", cfg, clock_meta, blocking=log_blocking, cpus=writers,
                                        live_port=live_port), time0, cfg.llc.tick_hz)
        frame_log = llc_log.recorder.frame

        def consume_and_log(rec: FrameRecord) -> None:
            consume(rec)
            frame_log(rec)
        run_consume: Callable[[FrameRecord], None] = consume_and_log
    else:
        run_consume = consume
    # The link shell's own clock is read only by its thread loop, which a lockstep run never starts.
    llc = LlcLink(cfg, llc_end, core, RealTimeClock(cfg.llc.tick_hz),
                  session_id=LLC_SESSION_ID, time_ns=vt, log=llc_log)
    hlc = HlcDaemon(cfg, hlc_end, scenario, session_id=HLC_SESSION_ID, time_ns=vt, recorder=hlc_rec,
                    log_time=lambda: time0 + vt.now_ns)
    tick_ns = 1_000_000_000 // cfg.llc.tick_hz
    timeline = Timeline(vt, EmulatedSchedule(up, down, vt, n, tick_ns), llc=llc, loop=loop, hlc=hlc,
                        consume=run_consume)

    periods = max(1, round(duration_s * cfg.llc.pwm_hz))
    wall0 = time.perf_counter()
    done = 0
    hal.open(clock)
    try:
        clock.start()
        if llc_log is not None:
            llc_log.start(time0, 0, f"lockstep run started: hal {hal.name}, {cfg.llc.pulse_scheme} PWM, "
                                    f"scenario {scenario.name}")
        for p in range(periods):
            if should_stop():
                break
            timeline.run_period(p)
            if llc_log is not None:
                llc_log.drain(time0 + vt.now_ns)
            if observe is not None:
                observe(p, hal)
            done = p + 1
            if pace is not None:
                pace(done)
    finally:
        wall_s = time.perf_counter() - wall0  # the run; finishing the files is counted apart
        hal.close()
        if llc_log is not None and hlc_rec is not None:
            end = time0 + loop.next_tick * tick_ns
            if closing_note is not None:
                hlc_rec.event(end, "info", closing_note())
            hlc_rec.event(end, "info", f"lockstep run ended after {done} periods")
            hlc_rec.sink.end()  # the three writers finish in parallel
            llc_log.finish(end, f"lockstep run ended after {loop.next_tick} ticks; valves "
                                f"{'safe' if hal.last_mask == 0 else 'NOT SAFE'}")
            hlc_rec.sink.close()
        if pinned is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, pinned[0])
    return LockstepResult(
        ticks=loop.next_tick, periods=done, wall_s=wall_s, llc=llc, hlc=hlc,
        finish_s=time.perf_counter() - wall0 - wall_s,
        loop=loop, scheduler=scheduler, valves_safe_at_end=hal.last_mask == 0, hal=hal,
        sinks=[] if llc_log is None or hlc_rec is None else
        [llc_log.sink, hlc_rec.sink, *([llc_log.truth[0].sink] if llc_log.truth else [])],
        uplink=up.counters(), downlink=down.counters(),
    )


def _pin_to_one_cpu() -> tuple[set[int], set[int]] | None:
    """Pin this process to its lowest allowed CPU; (the CPUs it had, {that CPU}), or None when
    there is only one CPU or pinning is refused."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = set(os.sched_getaffinity(0))
    if len(allowed) < 2:
        return None
    mine = {min(allowed)}
    try:
        os.sched_setaffinity(0, mine)
    except OSError:
        return None
    return allowed, mine


def summary(result: LockstepResult) -> dict[str, Any]:
    """The lockstep run's figures, with the same names as the two-process summary where they
    mean the same thing."""
    llc, hlc, sched = result.llc, result.hlc, result.scheduler
    sim_s = result.ticks / sched.tick_hz
    return {
        "sim_seconds": sim_s,
        "wall_seconds": result.wall_s,
        "realtime_factor": sim_s / result.wall_s if result.wall_s > 0 else None,
        "ticks": result.ticks,
        "periods": result.periods,
        "sensor_frames_sent": llc.node.sensor_frames_sent,
        "sensor_frames_received": hlc.sensors.received,
        "llc_handshakes": llc.session.counters.handshakes,
        "hlc_handshakes": hlc.session.counters.handshakes,
        "watchdog_trips": llc.session.counters.link_lost,
        "hlc_link_lost": hlc.session.counters.link_lost,
        "recoveries": list(getattr(hlc.scenario, "recoveries", ())),  # the scenario re-entered
        "duty_updates": llc.node.duty_updates,
        "stale_commands": llc.session.counters.stale_commands,
        "arrivals_taken": llc.node.arrivals_taken,
        **llc.node.latency.summary(),
        "transactions_ok": hlc.session.counters.txn_ok,
        "transactions_failed": hlc.session.counters.txn_failed,
        "law_runs": sched.counters.law_runs,
        "frames_dropped": sched.frames.dropped,
        "uplink_bytes": result.uplink.get("bytes_delivered", 0),
        "downlink_bytes": result.downlink.get("bytes_delivered", 0),
        "bytes_corrupted": sum(line.get("bytes_corrupted", 0) for line in (result.uplink, result.downlink)),
        # frames the receivers threw away (a CRC, COBS or header failure), at each end
        "llc_frames_rejected": _rejected(llc.receiver.counters()),
        "hlc_frames_rejected": _rejected(hlc.receiver.counters()),
        "sensor_frames_lost": llc.node.sensor_frames_sent - hlc.sensors.received,
        "valves_safe_at_end": result.valves_safe_at_end,
        **plant_summary(result.hal),
    }


def _rejected(counters: dict[str, int]) -> int:
    return sum(counters.get(k, 0) for k in ("crc_failures", "cobs_errors", "too_short", "too_long",
                                             "payload_errors", "version_mismatches", "unknown_types",
                                             "unauthenticated", "replayed"))


def plant_summary(hal: Hal) -> dict[str, Any]:
    """Where the simulated robot ended up (truth), for a plant that knows its body pose."""
    if hal.name != "sim":  # the others know no body; and MuJoCo loads only when chosen
        return {}
    from sim_backend.sim_hal import SimHal

    assert isinstance(hal, SimHal)
    x, y, z, roll, pitch, yaw = hal.body_pose()
    return {"body_pose_end": {"x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw},
            "truth_rows": hal.truth_recorder.pushed}
