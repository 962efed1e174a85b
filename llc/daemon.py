"""The LLC daemon's core (`robot3 llc`): a tick thread and a link thread, and what joins them.

Two threads in one process, split so that nothing in the tick path waits on I/O (the seed's
Figure 26 problem: a tick that shares its time with the serial port misses deadlines):

- **The tick thread** runs the real-time core (`llc.core.LlcCore`: the law, the scheduler, the
  sensor tap, the tick loop) on the real-time clock (`RealtimeSetup` applied) and the HAL. What
  the node changes for it, each hand-off, it adopts whole at the start of a tick (`llc.commits`:
  a ring the node commits to and the tick takes from; no lock, and no law ever sees half a
  hand-off), and the tick at which it did is logged with the hand-off. At the
  slot where the frame's last channel has been sampled, the slot hook `SensorTap` copies the
  counts into one of a few preallocated lists (a slice assignment: no allocation, never waits);
  if the link thread has fallen behind, the oldest frame is overwritten and counted as dropped.
- **The link thread** (`LlcLink`) does every byte of I/O and nothing else: it waits, reads,
  writes and hands off to the LLC node (`llc.node.LlcNode`: the session, the transactions,
  the watchdog and overrun guard, publishing to the law, LLC_STATUS). It sleeps until the next
  thing due — the next sensor frame, the next PWM period boundary, or command bytes
  (`LlcLink._sleep` says how it avoids waking at every burst). A sensor frame is encoded and
  written the moment the tap holds one, before anything else (`LinkWriter` says why "before"
  means "drop what has not started" rather than "reorder"). At each period boundary it hands
  the node the frames that arrived (`LlcNode.boundary`); command frames that arrive between
  boundaries it hands over as they come (`LlcNode.ingest`), so a command does not wait up to a
  period for the next boundary. It writes what the node returns.

Both threads keep time on the same `RealTimeClock` (its t0 and absolute deadlines), so period
p begins at the same instant for both; the link thread never asks the tick thread anything.
This is the one period timeline (`timeline.driver`) on a real clock: the boundary at the
period's first tick, the sensor frame right after the frame's last sampling tick, commands as
they arrive. Every hand-off is logged with its tick (`/llc/takes`), which is what lets `robot3
replay --into llc` repeat a real-time run's.

The GIL is shared: a tick that wakes while the link thread runs Python waits until that thread
yields, at most `sys.getswitchinterval()` (the daemon shell lowers it). The link thread holds
the GIL only for short bursts (decode, one session step, one encode) and sleeps in between.
The link thread must be started before `RealtimeSetup.apply()` (threads inherit the CPU pin
and SCHED_FIFO of their creator; the link thread must not compete with the tick for its CPU).
It then sets its own: every CPU but the tick's, and SCHED_FIFO just below the tick
(`link_thread_setup`). The priority is about the GIL, not the CPU: a SCHED_OTHER thread that
the kernel preempts while it holds the GIL keeps the tick waiting until it runs again, which
on a busy machine is a whole time slice (a 57 ms stall measured here with the HLC and the
relay beside it); a real-time link thread is not preempted by ordinary processes.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from config.schema import RealtimeConfig, Robot3Config
from hal.base import Hal
from llc.control.commanded import POSITION_MODES
from llc.control.valve_curve import ATTACHMENT_NAME as CURVES_ATTACHMENT
from llc.control.valve_curve import ValveCurves
from llc.core import LlcCore
from llc.frames import FrameQueue, FrameRecord
from llc.latency import LATE_EDGES_US
from llc.node import LlcNode
from llc.rtclock import RealTimeClock
from llc.rtsetup import RealtimeSetup, StepResult, beside_the_tick
from llc.tap import SensorTap

__all__ = ["LlcDaemon", "LlcLink", "LlcLog", "SensorTap", "link_thread_setup", "open_llc_log"]
from protocol import catalog as cat
from protocol.codec import Frame
from protocol.session import LinkState, Outgoing
from protocol.tap import TappedReceiver, wire_header
from protocol.transport import Transport
from protocol.wire import Receiver, link_codec
from protocol.writer import MAX_WAIT_S, LinkWriter

TimeNs = Callable[[], int]
if TYPE_CHECKING:
    from mcaplog.recorders import LlcRecorder, SimRecorder, TruthRing

    TruthSource = tuple[SimRecorder, TruthRing]
SENSOR_GRACE_NS = 20_000  # the tick's own work before the tap has the frame, after its deadline
SENSOR_POLL_S = 100e-6  # while a due sensor frame is not in the tap yet (a late tick)
READS_PER_WAKE = 16  # bounded read loop: 16 x 4096 bytes is far beyond one period of 115200 bps
ROUND_TRIP_START_NS = 14_000_000  # sensor frame out to its commands in, first guess (115200 bps line time)
ROUND_TRIP_STEP_NS = 500_000  # each time they were already there, the next wake comes this much sooner
ARRIVAL_POLL_NS = 1_000_000  # when they were not there yet: look again this much later ...
ARRIVAL_POLLS = 3  # ... this many times, then leave them to the boundary
IN_FLIGHT = 4  # sensor frames awaiting their commands, at most (older ones are forgotten)
FOLLOW_UP_START_NS = 4_500_000  # a frame's next command after its first, first guess (a command's line time)
TAIL_PROBE_EVERY = 8  # frames, while a frame's commands come all at once (no later one to look for)
ADOPTION_POLL_S = 50e-6  # a hand-off's commit: the tick adopts it at its next tick start ...
ADOPTION_WAIT_S = 0.1  # ... or, stalled this long, the take is logged at its own tick (counted)
LINK_PRIORITY_BELOW_TICK = 10  # the link thread's SCHED_FIFO priority, below the tick's


def link_thread_setup(rt: RealtimeConfig) -> list[StepResult]:
    """For the calling (link) thread: every CPU but the tick's, SCHED_FIFO below the tick."""
    return beside_the_tick(rt, LINK_PRIORITY_BELOW_TICK, "link")


class LlcLink:
    """The link thread: wait, read, write, hand off. One instance, one thread.

    `run()` waits for `started` (set once the clock has its t0), then loops until `stop()`.
    Each pass reads what has arrived, sends a sensor frame the tap holds, and hands the node
    (`llc.node.LlcNode`: the per-period logic) either the period boundary that is due or the
    command frames that arrived mid-period (taken as they arrive), then writes what the node
    returns. Everything here is outside the tick path; the only things it shares with the tick
    thread are the scheduler's commits (the node's hand-offs, `llc.commits`: after each, this
    thread waits for the tick to adopt it and logs that tick), the tap's ring (popped here)
    and the loop's counters (read by the node).
    """

    def __init__(self, cfg: Robot3Config, transport: Transport, core: LlcCore, clock: RealTimeClock, *,
                 session_id: int = 0, time_ns: TimeNs = time.perf_counter_ns, realtime: bool = False,
                 log: LlcLog | None = None) -> None:
        self.cfg = cfg
        self.realtime = realtime  # apply link_thread_setup when the thread starts
        self.rt_steps: list[StepResult] = []
        self.transport = transport
        self.law, self.tap, self.loop = core.law, core.tap, core.loop
        self.clock = clock
        self.time_ns = time_ns
        self.n = cfg.llc.ticks_per_period
        self.codec = link_codec(cfg.link, cat.ROLE_LLC)  # plain, or authenticated with a key file
        self.log = log
        self.receiver: Receiver = self.codec.receiver()
        if log is not None:  # every frame that arrives, with its fate, for the log
            self.receiver = TappedReceiver(self.receiver, self._received_frame)
        self.decoder = self.receiver.decoder  # the byte-level counters
        self.writer = LinkWriter(transport)
        self.node = LlcNode(cfg, core.law, core.loop, core.tap, self, session_id=session_id,
                            log=self if log is not None else None)
        self.session = self.node.session
        self.started = threading.Event()
        # called at the end of every pass, in this thread (the shell's systemd watchdog ping:
        # `deploy.sdnotify.LivenessPinger.poll`); must not block
        self.on_pass: Callable[[], None] | None = None
        self.error: BaseException | None = None
        self.period = 0  # the next period boundary to step
        self.passes = 0  # wake-ups of the thread (two a period, and one or two as commands arrive)
        self.periods_skipped = 0  # boundaries the thread was too late for (stepped once, at the newest)
        self.adoptions_late = 0  # commits the tick had not adopted after ADOPTION_WAIT_S
        self.threaded = False  # run() is this shell's thread: the tick loop runs beside it
        self.step_late_max_ns = 0  # how late after its boundary a period was stepped
        self._last_sensor_tick = -1
        self._stop = False
        self._inbox: list[tuple[Frame, cat.Message]] = []
        # the sensor frames whose commands are not in yet, oldest first: [period, sent ns, looks
        # that found nothing]. The round trip (19-20 ms at 115200 bps with the HLC's step) is
        # longer than a period, so two are in flight at once: the wake (`_sleep`) is for the
        # oldest, and a frame's commands found at any pass teach the round trip
        self._in_flight: deque[list[int]] = deque(maxlen=IN_FLIGHT)
        self._round_trip_ns = ROUND_TRIP_START_NS
        # the commands of one sensor frame come one after another (FOOT_FORCES, then
        # JOINT_SETPOINTS: 4-5 ms apart at 115200 bps); the round trip is learned from the first,
        # and the rest are looked for once, the learned gap after it: [frame, first taken ns,
        # looked]. Without that look they waited for the next wake, the next sensor frame's
        # send, 6-7 ms later (loop latency p99 26 ms)
        self._tail: list[int] | None = None
        self._follow_up_ns = FOLLOW_UP_START_NS
        self._takes_seen = 0
        self._tails_missed = 0  # in a row: frames whose commands all came at once (or one only)

    # ---- LinkIo and NodeLog, for the node ---------------------------------------------
    def rx_errors(self) -> tuple[int, int]:
        return self.decoder.crc_failures, self.decoder.bytes_discarded

    def tx_dropped(self) -> int:
        return self.writer.frames_dropped

    def counters(self) -> dict[str, int]:
        return {**self.receiver.counters(), **self.writer.counters()}

    def event(self, level: str, text: str) -> None:
        assert self.log is not None
        self.log.recorder.event(self.log_time(self.time_ns()), level, text)

    def status(self, record: dict[str, Any]) -> None:
        assert self.log is not None
        now = self.log_time(self.time_ns())
        self.log.recorder.status(now, {**record, "log_dropped": self.log.sink.dropped})

    # ---- thread control -------------------------------------------------------------
    def stop(self) -> None:
        self._stop = True

    def run(self) -> None:
        """The thread body. An exception stops the daemon with valves safe, and is kept."""
        try:
            self.threaded = True
            if self.realtime:
                self.rt_steps = link_thread_setup(self.cfg.realtime)
            while not self.started.wait(0.05):
                if self._stop:
                    return
            self.period = 0
            while not self._stop:
                self._pass()
        except BaseException as exc:  # reported by the main thread; valves go safe first
            self.error = exc
            self.loop.scheduler.estop()  # at once, not staged: no hand-off will commit it
            self.loop.request_stop()

    def _pass(self) -> None:
        self.passes += 1
        self.receive()
        self.send_sensor_frames()
        now = self.time_ns()
        boundary = self.clock.deadline_ns(self.period * self.n)
        # the first tick the tick thread has not begun: the first that sees what is published now
        take_tick = self.loop.started_tick + 1
        if now >= boundary:
            current = (now - self.clock.t0_ns) * self.clock.tick_hz // 1_000_000_000 // self.n
            if current > self.period:  # a stall: step once, at the newest boundary
                self.periods_skipped += current - self.period
                self.period = current
                boundary = self.clock.deadline_ns(current * self.n)
            self.step_late_max_ns = max(self.step_late_max_ns, now - boundary)
            self.step_period(self.period, take_tick)
            self.period += 1
        elif self.period > 0 and self._inbox:
            self.take_arrivals(self.period - 1, take_tick)
        self._arrival_check(self.time_ns())
        self.writer.flush()
        if self.log is not None:
            self.log.drain(self.log_time(self.time_ns()))
        if self.on_pass is not None:
            self.on_pass()
        self._sleep()

    def log_time(self, now_ns: int) -> int:
        """Log time (Unix ns) of a reading of this thread's clock."""
        assert self.log is not None
        return self.log.time0_ns + (now_ns - self.log.clock_zero_ns)

    def _received_frame(self, raw: bytes, result: str, msg_type: int, seq: int) -> None:
        assert self.log is not None
        self.log.recorder.link_frame(self.log_time(self.time_ns()), 0, raw, result, msg_type, seq)

    def _send(self, wire: bytes, urgent: bool = False) -> None:
        if urgent:
            self.writer.send_urgent(wire)
        else:
            self.writer.send(wire)
        if self.log is not None:
            self.log.recorder.link_frame(self.log_time(self.time_ns()), 1, wire, "sent", *wire_header(wire))

    def _sleep(self) -> None:
        """Sleep until the next thing due: the sensor frame, the period boundary, room for a
        partial write — or the commands computed from the newest sensor frame. Those are taken
        as they arrive, but the thread is not woken by arriving bytes: that is up to one wake
        per 0.5 ms from the relay, and each takes the GIL from the tick and, at this thread's
        SCHED_FIFO priority, the CPU from the HLC beside it (measured: waking on bytes, twice
        the wake-ups, more tick overruns and three to ten times the watchdog trips of taking
        them at the boundary only, on this 2-CPU machine). Instead it wakes once at the time
        they came last period (the round trip since the sensor frame went out, learned: half a
        millisecond sooner each time they were already in, at the time found when they were
        not), and looks again a few times a millisecond apart before leaving them to the
        boundary. A frame's later commands (JOINT_SETPOINTS after FOOT_FORCES) are looked for the
        same way, the learned gap after its first was taken (`_tail_check`)."""
        if self.tap.pending:
            return
        now = self.time_ns()
        due = self.clock.deadline_ns(self.period * self.n)
        frame = self.period - 1  # the frame whose sensor data comes next (its period has begun)
        if frame >= 0 and self._last_sensor_tick < frame * self.n:
            sensor_due = self.clock.deadline_ns(frame * self.n + self.tap.slot) + SENSOR_GRACE_NS
            due = min(due, sensor_due if now < sensor_due else now + round(SENSOR_POLL_S * 1e9))
        if self.writer.pending_bytes:
            due = min(due, now + round(MAX_WAIT_S * 1e9))
        if self._in_flight and self._in_flight[0][2] <= ARRIVAL_POLLS:
            expected = self._in_flight[0][1] + self._round_trip_ns
            due = min(due, expected if now < expected else now + ARRIVAL_POLL_NS)
        tail = self._tail
        if tail is not None:
            due = min(due, max(now, tail[1] + self._follow_up_ns + tail[2] * ARRIVAL_POLL_NS))
        if due > now:
            time.sleep((due - now) / 1e9)

    def _arrival_check(self, now: int) -> None:
        """After a hand-off: are a sent sensor frame's commands in? Learn the round trip, and
        the gap from a frame's first command to its next (`_tail`)."""
        self._tail_check(now)
        flight = self._in_flight
        if not flight:
            return
        newest = self.node.latency.last_frame
        found = None
        while flight and newest is not None and flight[0][0] <= newest:
            found = flight.popleft()  # its commands (or a newer frame's) are taken
        if found is not None:
            took = now - found[1]
            if found[2] == 0:  # already there at the first look: look sooner next time
                self._round_trip_ns = max(0, min(self._round_trip_ns, took) - ROUND_TRIP_STEP_NS)
            else:  # found after looks that missed them (or at a later wake): that is the time
                self._round_trip_ns = took
        elif now >= flight[0][1] + self._round_trip_ns:
            flight[0][2] += 1

    def _tail_check(self, now: int) -> None:
        latency = self.node.latency
        if latency.takes != self._takes_seen:  # a command was taken in this pass
            self._takes_seen = latency.takes
            frame, tail = latency.last_taken_frame, self._tail
            if frame is not None and tail is not None and frame == tail[0]:
                took = now - tail[1]  # a later command of the frame: the gap, learned as the round trip
                if tail[2] == 0:
                    self._follow_up_ns = max(0, min(self._follow_up_ns, took) - ROUND_TRIP_STEP_NS)
                else:
                    self._follow_up_ns = took
                self._tail, self._tails_missed = None, 0
            elif frame is not None and (tail is None or frame > tail[0]):
                # its first: look for the next, a gap later; after two frames without a next one
                # (an HLC that sends one sensor-dependent command, or both at once), every 8th only
                probe = self._tails_missed < 2 or frame % TAIL_PROBE_EVERY == 0
                self._tail = [frame, now, 0] if probe else None
        tail = self._tail
        if tail is not None and now >= tail[1] + self._follow_up_ns + tail[2] * ARRIVAL_POLL_NS:
            tail[2] += 1  # looked (this pass) and nothing came
            if tail[2] > ARRIVAL_POLLS:
                self._tail = None
                self._tails_missed += 1

    # ---- receive ----------------------------------------------------------------------
    def receive(self) -> None:
        read = self.transport.read
        for _ in range(READS_PER_WAKE):
            data = read(4096)
            if not data:
                return
            self._inbox.extend(self.receiver.feed_messages(data))

    def _taken(self) -> list[tuple[Frame, cat.Message]]:
        received, self._inbox = self._inbox, []
        return received

    # ---- transmit ---------------------------------------------------------------------
    def _write(self, frames: list[Outgoing]) -> None:
        for out in frames:
            self._send(self.codec.encode(out.message, out.seq, out.credit, out.ack))

    def send_sensor_frames(self) -> None:
        while (item := self.tap.pop()) is not None:
            first_tick, counts = item
            out = self.node.sensor_frame(first_tick, counts, len(self._inbox))
            self._send(self.codec.encode(out.message, out.seq, out.credit, out.ack), urgent=True)
            self._last_sensor_tick = first_tick
            self._in_flight.append([first_tick // self.n, self.time_ns(), 0])

    # ---- hand-offs to the node --------------------------------------------------------
    def step_period(self, period: int, take_tick: int | None = None, sensor: int | None = None) -> None:
        """The period boundary (`take_tick`: the first tick that can see what the node
        publishes; the boundary's own, period · N, when on time; `sensor`: the sensor frame
        whose pots the node reads, None: the newest sent)."""
        tick = period * self.n if take_tick is None else take_tick
        received = self._taken()
        out = self.node.boundary(period, tick, received, sensor)
        self._log_take(period, self._adopted(tick), "boundary", len(received))
        self._write(out)

    def take_arrivals(self, period: int, take_tick: int, sensor: int | None = None) -> None:
        """Command frames that arrived during `period`, taken now (at `take_tick`)."""
        received = self._taken()
        if received:
            out = self.node.ingest(period, take_tick, received, sensor)
            self._log_take(period, self._adopted(take_tick), "arrival", len(received))
            self._write(out)

    def _adopted(self, take_tick: int) -> int:
        """The tick at whose start the tick thread adopted the hand-off's commit. Beside a
        running tick loop (the daemon) this thread waits for it — the next tick start, unless
        the tick is late — before the next hand-off, so commits never pile up; on a timeline
        the loop has not run on, the commit is adopted at the next tick it runs, `take_tick`."""
        seq = self.node.last_commit
        if seq is None or not self.threaded:
            return take_tick
        commits, give_up = self.node.commits, self.time_ns() + round(ADOPTION_WAIT_S * 1e9)
        while (tick := commits.adopted_at(seq)) is None:
            if self._stop or self.loop.stop_requested:  # the tick loop is ending: it may never
                return take_tick
            if self.time_ns() >= give_up:
                self.adoptions_late += 1
                return take_tick
            time.sleep(ADOPTION_POLL_S)
        return tick

    def _log_take(self, period: int, tick: int, kind: str, frames: int) -> None:
        """After the node's commit was adopted, before what it sends (the frames logged since
        the last take are this one's)."""
        if self.log is not None:
            sensor = self.node.computed_from
            self.log.recorder.take(self.log_time(self.time_ns()), period, tick, kind, frames,
                                   -1 if sensor is None else sensor, self.node.commands.valves_stopped)


class LlcLog:
    """The LLC's log: its recorder, its sink, and the frames and plant truth it drains.

    `drain` runs in the link thread (or the lockstep loop): the scheduler's frames come out of
    the tick's bounded queue here, and the sim plant's truth rows out of its ring; if nobody
    drains fast enough those structures drop and count, and the tick never notices."""

    def __init__(self, recorder: LlcRecorder, frames: FrameQueue | None, time0_ns: int,
                 truth: TruthSource | None = None, source: str = "realtime") -> None:
        self.source = source  # "realtime" or "simulated": which clock the log times come from
        self.clock_zero_ns = 0
        self.recorder = recorder
        self.sink = recorder.sink
        self.frames = frames
        self.time0_ns = time0_ns
        self.truth = truth

    def start(self, time0_ns: int, clock_zero_ns: int, message: str) -> None:
        """The clock has started: tick 0 is at `time0_ns` (Unix ns) and at `clock_zero_ns` on
        the link thread's own clock (perf_counter_ns in the daemon, 0 on a virtual clock)."""
        self.time0_ns = time0_ns
        self.clock_zero_ns = clock_zero_ns
        self.recorder.time0_ns = time0_ns
        clock = {"source": self.source, "time0_ns": str(time0_ns), "tick_hz": str(self.recorder.tick_hz)}
        self.sink.add_metadata("robot3.clock", clock)
        if self.truth is not None:
            self.truth[0].time0_ns = time0_ns
            self.truth[0].sink.add_metadata("robot3.clock", clock)
        self.recorder.event(time0_ns, "info", message)

    def finish(self, now_log_ns: int, message: str, level: str = "info") -> None:
        """Drain what is left, say how it ended, finalise the files."""
        self.drain(now_log_ns)
        self.recorder.event(now_log_ns, level, message)
        sinks = [self.sink, *([self.truth[0].sink] if self.truth is not None else [])]
        for sink in sinks:
            sink.end()  # every writer finishes its file at once, then we wait for them all
        for sink in sinks:
            sink.close()

    def drain(self, now_log_ns: int) -> None:
        frames = self.frames
        if frames is not None:
            while (rec := frames.pop()) is not None:
                self.recorder.frame(rec)
                frames.release(rec)
        if self.truth is not None:
            recorder, ring = self.truth
            rows = ring.drain()
            if len(rows):
                recorder.truth(rows)
            recorder.sink.pump()
        self.sink.pump()


def open_llc_log(directory: str | Path | None, cfg: Robot3Config, hal: Hal, frames: FrameQueue | None,
                 source: str, time0_ns: int = 0, blocking: bool = False,
                 writer_cpus: frozenset[int] | None = None, live_port: int | None = None,
                 curves: ValveCurves | None = None) -> LlcLog:
    """The LLC's `llc.mcap` in `directory`, and the plant's `sim.mcap` when the HAL is the
    simulator (it runs in this process, so its truth is logged from here). `curves`: the law's
    valve curves, attached to `llc.mcap` as `valve_curves.json` when any valve has a table (the
    active curve set is part of the logged config; the replay runs on it)."""
    from mcaplog.recorders import LlcRecorder, SimRecorder, make_sink
    from mcaplog.writer import Attachment

    clock = {"source": source, "time0_ns": str(time0_ns), "tick_hz": str(cfg.llc.tick_hz)}
    llc_attachments = []
    if curves is not None and curves.tables():
        llc_attachments.append(Attachment(CURVES_ATTACHMENT, "application/json",
                                          json.dumps(curves.to_json()).encode()))
    sink = make_sink(directory, "llc", cfg, clock, attachments=llc_attachments, blocking=blocking,
                     cpus=writer_cpus, live_port=live_port)
    truth: TruthSource | None = None
    ring = getattr(hal, "truth_recorder", None)
    if ring is not None:
        attachments: list[Attachment] = getattr(hal, "attachments", list)()
        sim_sink = make_sink(directory, "sim", cfg, clock, attachments=attachments, blocking=blocking,
                             cpus=writer_cpus, live_port=live_port)
        truth = (SimRecorder(sim_sink, cfg.llc.tick_hz, time0_ns, ring.columns), ring)
    return LlcLog(LlcRecorder(sink, cfg, time0_ns), frames, time0_ns, truth, source)


def _discard(frame: FrameRecord) -> None:
    """Without a log nobody takes the frames: the loop releases them at once."""


class LlcDaemon:
    """The whole LLC: scheduler, HAL, clock, tick loop, link thread. The shell opens the port
    and the HAL backend, calls `run`, and closes the port afterwards.

    `run` blocks in the calling thread, which becomes the tick thread; `request_stop` (from a
    signal handler or another thread) ends it at the next frame boundary.
    """

    def __init__(self, cfg: Robot3Config, transport: Transport, hal: Hal, *,
                 clock: RealTimeClock | None = None, session_id: int = 0,
                 log_dir: str | Path | None = None, live_port: int | None = None) -> None:
        self.cfg = cfg
        self.transport = transport
        self.hal = hal
        self.clock = clock or RealTimeClock(cfg.llc.tick_hz, cfg.realtime.spin_s)
        core = LlcCore.build(cfg, hal, self.clock)
        self.law, self.scheduler, self.tap, self.loop = core.law, core.scheduler, core.tap, core.loop
        self.sensor_slot = core.sensor_slot
        self.session_id = session_id
        # the writers stay off the tick's CPU (realtime.cpu), where they would preempt it
        from mcaplog.recorders import writer_cpus  # (before the real-time setup pins anything)

        cpus = writer_cpus((cfg.realtime.cpu,) if cfg.realtime.cpu >= 0 else ())
        self.log = (open_llc_log(log_dir, cfg, hal, self.scheduler.frames, "realtime", writer_cpus=cpus,
                                 live_port=live_port, curves=self.law.spring.curves)
                    if log_dir is not None or live_port is not None else None)
        self.link = LlcLink(cfg, transport, core, self.clock, session_id=session_id, log=self.log)
        self.session = self.link.session
        self.steps: list[StepResult] = []
        self.ticks = 0
        self.wall_s = 0.0
        self.interrupted = False
        # called once the tick loop is about to run (the clock started, the log opened, the link
        # thread not yet let go): the shell's real-time report and systemd READY=1
        self.on_ready: Callable[[], None] | None = None

    def request_stop(self) -> None:
        self.interrupted = True
        self.loop.request_stop()

    def run(self, duration_s: float | None = None, setup: RealtimeSetup | None = None) -> dict[str, Any]:
        """Run until `duration_s` (rounded up to whole frames), `request_stop`, or a failure;
        return the summary. Valves are safe (HAL closed) when it returns or raises."""
        n = self.scheduler.n
        total = None if duration_s is None else max(1, -(-round(duration_s * self.cfg.llc.tick_hz) // n)) * n
        chunk = n * self.cfg.llc.pwm_hz  # one second per call; the loop stops at frame ends anyway
        self.link.realtime = setup is not None
        thread = threading.Thread(target=self.link.run, name="llc-link", daemon=True)
        thread.start()  # before setup.apply(): the link thread must not inherit the pin and FIFO
        wall0 = time.perf_counter()
        try:
            self.hal.open(self.clock)
            try:
                if setup is not None:
                    self.steps = setup.apply()
                self.clock.start()
                if self.log is not None:
                    self.log.start(self.clock.t0_wall_ns, self.clock.t0_ns,
                                   f"llc started: hal {self.hal.name}, {self.cfg.llc.pulse_scheme} PWM, "
                                   f"port {self.transport.name}")
                if self.on_ready is not None:
                    # before the link thread starts its passes: it owns the log's recorder
                    # from then on, and the hook may write to it (the real-time report)
                    self.on_ready()
                self.link.started.set()
                # with a log the link thread takes the frames out of the queue; else nobody needs them
                consume = None if self.log is not None else _discard
                while not self.loop.stop_requested and (total is None or self.ticks < total):
                    todo = chunk if total is None else min(chunk, total - self.ticks)
                    self.ticks += self.loop.run(todo, consume=consume).ticks
            finally:
                self.scheduler.estop()
                # every valve de-energized now, while this thread is still the real-time one
                # (restored, it may wait behind anything); for the plant this also ends its
                # ticks, so it does not take the quiet that follows for a stall
                self.hal.safe_state()
                if setup is not None:
                    setup.restore()
                self.hal.close()
        finally:
            self.link.stop()
            thread.join(timeout=2.0)
            self.wall_s = time.perf_counter() - wall0
            if self.log is not None:
                safe = self.hal.last_mask == 0
                failure = sys.exc_info()[1] or self.link.error
                why = f" by a fault: {type(failure).__name__}: {failure}" if failure is not None else ""
                self.log.finish(self.link.log_time(self.link.time_ns()), f"llc stopped{why} after "
                                f"{self.ticks} ticks; valves {'safe' if safe else 'NOT SAFE'}",
                                level="error" if failure is not None else "info")
        if self.link.error is not None:
            raise self.link.error
        return self.summary()

    def summary(self) -> dict[str, Any]:
        hist = self.loop.histogram
        link, node, session = self.link, self.link.node, self.session
        state = LinkState(session.state)
        return {
            "role": "llc",
            "hal": self.hal.name,
            "pulse_scheme": self.cfg.llc.pulse_scheme,
            "port": self.transport.name,
            "interrupted": self.interrupted,
            "wall_seconds": round(self.wall_s, 3),
            "tick_hz": self.cfg.llc.tick_hz,
            "ticks": self.ticks,
            "frames": self.scheduler.counters.frames,
            "overruns": hist.overruns,
            "skipped_ticks": self.loop.skips.skipped_ticks,  # in stalls (`llc.runner`'s skip policy)
            "skip_events": self.loop.skips.written,
            "late_max_us": round(hist.max_ns / 1000.0, 1),
            "late_p50_us": round(hist.percentile_ns(0.5) / 1000.0, 1),
            "late_p99_us": round(hist.percentile_ns(0.99) / 1000.0, 1),
            "late_p999_us": round(hist.percentile_ns(0.999) / 1000.0, 1),
            "late_histogram": {"edges_us": list(LATE_EDGES_US), "counts": hist.bucket_counts(LATE_EDGES_US)},
            "sensor_slot": self.sensor_slot,
            "t0_monotonic_ns": self.clock.t0_ns,
            "sensor_frames_sent": node.sensor_frames_sent,
            "sensor_frames_sent_in_session": node.sensor_frames_in_session,
            "sensor_frames_dropped": self.tap.dropped,
            "status_sent": node.status_sent,
            "frames_in": session.counters.frames_in,
            "handshakes": session.counters.handshakes,
            "watchdog_trips": session.counters.link_lost,
            "overrun_trips": node.overrun_trips,
            "duty_updates": node.duty_updates,
            "joints_open_loop": sum(node.commands.open_loop),
            "joints_position": sum(m in POSITION_MODES for m in node.modes),
            "joint_faults": {self.cfg.robot.joints[j].name: int(code)
                             for j, code in enumerate(self.law.spring.faults) if code},
            "foot_force_updates": node.foot_force_updates,
            "foot_forces_refused": node.foot_forces_refused,
            "estop_engaged": node.estopped,
            "final_state": state.name.lower(),
            "valves_safe_at_end": self.hal.last_mask == 0 and self.scheduler.output == 0,
            "periods_stepped": node.periods_stepped,
            "link_passes": link.passes,
            "periods_skipped": link.periods_skipped,
            "adoptions_late": link.adoptions_late,
            "step_late_max_us": round(link.step_late_max_ns / 1000.0, 1),
            "credit_exceeded": node.credit_exceeded,
            "arrivals_taken": node.arrivals_taken,
            "stale_commands": session.counters.stale_commands,
            **node.latency.summary(),
            "link": dataclasses.asdict(session.counters),
            "decoder": self.link.receiver.counters(),  # with the authentication counters when on
            "writer": link.writer.counters(),
            "transport": self.transport.counters(),
            "law_runs": self.scheduler.counters.law_runs,
            "law_errors": self.scheduler.counters.law_errors,
            "rt": {step.name: step.applied for step in (*self.steps, *link.rt_steps)},
            "rt_detail": {step.name: step.detail for step in (*self.steps, *link.rt_steps)},
        }
