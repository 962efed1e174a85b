"""The LLC daemon's core (`robot3 llc`): a tick thread and a link thread, and what joins them.

Two threads in one process, split so that nothing in the tick path waits on I/O (the seed's
Figure 26 problem: a tick that shares its time with the serial port misses deadlines):

- **The tick thread** runs `TickLoop` on the real-time clock (`RealtimeSetup` applied), the HAL
  and the scheduler core with `OpenLoopDuty` as its control law. The law reads one attribute,
  the duty snapshot the link thread published (a tuple, replaced whole by one assignment:
  atomic under the GIL, so no lock is taken and no torn value is ever read). At the slot where
  the frame's last channel has been sampled, the slot hook `SensorTap` copies the counts into one
  of a few preallocated lists (a slice assignment: no allocation, never waits); if the link
  thread has fallen behind, the oldest frame is overwritten and counted as dropped.
- **The link thread** does every byte of I/O. It sleeps until the next thing due: the next
  sensor frame or the next PWM period boundary, and reads what has arrived when it wakes
  (`LlcLink._sleep` says why arriving bytes do not wake it). A sensor frame is encoded and
  written the moment the tap holds one, before anything else (`LinkWriter` says why "before"
  means "drop what has not started" rather than "reorder"). At each period boundary it steps
  `LlcSession` with the frames that arrived, writes what the session returns plus an
  LLC_STATUS every `link.status_periods`, and publishes the new duty snapshot.

Both threads keep time on the same `RealTimeClock` (its t0 and absolute deadlines), so period
p begins at the same instant for both; the link thread never asks the tick thread anything.
This is `protocol.lockstep`'s timeline on a real clock: the session steps at the period's
first tick, the sensor frame leaves right after the frame's last sampling tick.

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
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from config.schema import RealtimeConfig, Robot3Config
from hal.base import Hal
from llc.control.commanded import POSITION_MODES, CommandedLaw
from llc.control.joint_law import FAULT_JUMP, FAULT_NUMERIC, FAULT_RAIL_HIGH, FAULT_RAIL_LOW
from llc.control.valve_curve import ATTACHMENT_NAME as CURVES_ATTACHMENT
from llc.control.valve_curve import ValveCurves
from llc.frames import FrameQueue, FrameRecord
from llc.laws import OpenLoopDuty
from llc.loop_latency import LoopLatency
from llc.params import LlcParams
from llc.rtclock import RealTimeClock
from llc.rtsetup import RealtimeSetup, StepResult
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from protocol import catalog as cat
from protocol.codec import Frame
from protocol.freshness import SENSOR_DEPENDENT
from protocol.session import Identity, LinkState, LlcSession
from protocol.tap import TappedReceiver, wire_header
from protocol.transport import Transport
from protocol.wire import Receiver, link_codec
from protocol.writer import MAX_WAIT_S, LinkWriter

TimeNs = Callable[[], int]
if TYPE_CHECKING:
    from mcaplog.recorders import LlcRecorder, SimRecorder
    from sim_backend.truth import TruthRecorder

    TruthSource = tuple[SimRecorder, TruthRecorder]
SENSOR_GRACE_NS = 20_000  # the tick's own work before the tap has the frame, after its deadline
SENSOR_POLL_S = 100e-6  # while a due sensor frame is not in the tap yet (a late tick)
READS_PER_WAKE = 16  # bounded read loop: 16 x 4096 bytes is far beyond one period of 115200 bps
LATE_EDGES_US = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 125.0, 200.0, 500.0, 1000.0, 2000.0)
TAP_CAPACITY = 4  # sensor frames waiting for the link thread; older ones are stale anyway
LINK_PRIORITY_BELOW_TICK = 10  # the link thread's SCHED_FIFO priority, below the tick's


def link_thread_setup(rt: RealtimeConfig) -> list[StepResult]:
    """For the calling (link) thread: every CPU but the tick's, SCHED_FIFO below the tick.
    Each step best effort and reported, like `RealtimeSetup`; nothing to undo (the thread ends)."""
    results = []
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
    others = cpus - {rt.cpu}
    if rt.cpu < 0 or not others:
        results.append(StepResult("link_affinity", False, "no CPU to keep the tick's to itself"))
    else:
        try:
            os.sched_setaffinity(0, others)
            results.append(StepResult("link_affinity", True, f"cpus {sorted(others)}"))
        except OSError as exc:
            results.append(StepResult("link_affinity", False, str(exc)))
    priority = rt.fifo_priority - LINK_PRIORITY_BELOW_TICK
    if rt.fifo_priority <= 0:
        results.append(StepResult("link_sched_fifo", False, "not requested (realtime.fifo_priority = 0)"))
    else:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, priority)))
            results.append(StepResult("link_sched_fifo", True, f"SCHED_FIFO priority {max(1, priority)}"))
        except (OSError, AttributeError) as exc:
            results.append(StepResult("link_sched_fifo", False, str(exc)))
    return results


class SensorTap:
    """The slot hook: hands each frame's counts to the link thread the moment they are in.

    Called by `TickLoop` in the tick at `slot` (the frame's last sampling slot). Real-time and
    allocation-free: the counts are copied into one of `capacity` preallocated lists (a slice
    assignment) and the producer's count goes up. One producer (the tick), one consumer (the
    link thread, `pop`), no lock: the tick never waits. A consumer `capacity` frames behind
    finds the oldest overwritten; those are counted in `dropped` (stale anyway).
    """

    def __init__(self, raw: list[int], slot: int, capacity: int = TAP_CAPACITY) -> None:
        self.raw = raw
        self.slot = slot
        self.capacity = capacity
        self._counts = [[0] * len(raw) for _ in range(capacity)]
        self._first_tick = [0] * capacity
        self.pushed = 0  # written by the tick only
        self._popped = 0  # written by the consumer only
        self._skipped = 0

    def __call__(self, tick: int) -> None:
        i = self.pushed % self.capacity
        self._counts[i][:] = self.raw
        self._first_tick[i] = tick - self.slot
        self.pushed += 1  # last: the slot is complete before the consumer can see it

    @property
    def pending(self) -> int:
        return min(self.pushed - self._popped, self.capacity)

    @property
    def dropped(self) -> int:
        return self._skipped + max(0, self.pushed - self.capacity - self._popped)

    def pop(self) -> tuple[int, tuple[int, ...]] | None:
        """The oldest frame not yet taken, as (first tick, counts), or None. Not real-time."""
        while True:
            pushed = self.pushed
            if self._popped >= pushed:
                return None
            if pushed - self._popped > self.capacity:  # overwritten while we were away
                self._skipped += pushed - self.capacity - self._popped
                self._popped = pushed - self.capacity
            i = self._popped % self.capacity
            item = self._first_tick[i], tuple(self._counts[i])
            if self.pushed - self._popped <= self.capacity:  # not overwritten during the copy
                self._popped += 1
                return item


class LlcLink:
    """The link thread's work: receive, supervise, transmit. One instance, one thread.

    `run()` waits for `started` (set once the clock has its t0), then loops until `stop()`.
    Everything here is outside the tick path; the only things it shares with the tick thread
    are the law's snapshot (written here), the tap's ring (popped here) and the loop's
    counters (read here).
    """

    def __init__(self, cfg: Robot3Config, transport: Transport, law: OpenLoopDuty | CommandedLaw,
                 tap: SensorTap, loop: TickLoop, clock: RealTimeClock, *, session_id: int = 0,
                 time_ns: TimeNs = time.perf_counter_ns, realtime: bool = False,
                 log: LlcLog | None = None) -> None:
        self.cfg = cfg
        self.realtime = realtime  # apply link_thread_setup when the thread starts
        self.rt_steps: list[StepResult] = []
        self.transport = transport
        # HELLO's identity from the same config on both sides (Identity.from_config)
        self.session = LlcSession(cfg.link, Identity.from_config(cfg, session_id), self.transaction,
                                  on_session=self._reset_modes)
        self.law = law
        self.tap = tap
        self.loop = loop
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
        self.started = threading.Event()
        # called at the end of every pass, in this thread (the shell's systemd watchdog ping:
        # `tools.sdnotify.LivenessPinger.poll`); must not block
        self.on_pass: Callable[[], None] | None = None
        self.error: BaseException | None = None
        self.modes = [cat.MODE_DISABLED] * len(cfg.robot.joints)
        self.gains: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * len(cfg.robot.joints)
        self.hold = [0.0] * len(cfg.robot.joints)  # a position joint's set-point until JOINT_SETPOINTS
        self.positional = isinstance(law, CommandedLaw)  # the position modes are available
        self.estopped = False  # ESTOP engaged by the HLC: latched until an ESTOP release, across sessions
        self._logged_faults = [0] * len(cfg.robot.joints)  # the spring law's faults last logged
        self.params = (LlcParams(law, [j.name for j in cfg.robot.joints], self._param_changed)
                       if isinstance(law, CommandedLaw) else None)
        self.period = 0  # the next period boundary to step
        self.periods_stepped = 0
        self.passes = 0  # wake-ups of the thread (two a period when all is well)
        self.periods_skipped = 0  # boundaries the thread was too late for (stepped once, at the newest)
        self.step_late_max_ns = 0  # how late after its boundary a period was stepped
        self.sensor_frames_sent = 0
        self.sensor_frames_in_session = 0
        self.status_sent = 0
        self.credit_exceeded = 0  # command frames beyond the credit window in one period
        self.duty_updates = 0  # distinct DUTY_CYCLES messages applied
        self.foot_force_updates = 0  # distinct FOOT_FORCES handed to the background work
        self.foot_forces_refused = 0  # ... refused (non-finite or beyond the bound: no torque)
        self._forces_seen: object = None  # the FOOT_FORCES message last handed over
        self._last_sensor_tick = -1
        self._stop = False
        self._inbox: list[tuple[Frame, cat.Message]] = []
        self._published: tuple[object, ...] | None = None
        self._last_overruns = 0
        self._overrun_ring = [0] * max(1, cfg.llc.pwm_hz)  # per-period overruns, the last second
        self._overrun_window = 0
        self._overrun_total = 0
        self.overrun_trips = 0
        # the tick loop's count of late ticks (a test injects its own)
        self.overrun_count: Callable[[], int] = lambda: self.loop.histogram.overruns
        self._last_drops = 0
        self._last_state = self.session.state
        self.latency = LoopLatency(cfg.llc.tick_hz, self.n, tap.slot)
        self._latency_seen: dict[type, object] = {}  # the command last measured, by type

    # ---- thread control -------------------------------------------------------------
    def stop(self) -> None:
        self._stop = True

    def run(self) -> None:
        """The thread body. An exception stops the daemon with valves safe, and is kept."""
        try:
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
            self.law.publish_safe()
            self.loop.request_stop()

    def _pass(self) -> None:
        self.passes += 1
        self.receive()
        self.send_sensor_frames()
        now = self.time_ns()
        boundary = self.clock.deadline_ns(self.period * self.n)
        if now >= boundary:
            current = (now - self.clock.t0_ns) * self.clock.tick_hz // 1_000_000_000 // self.n
            if current > self.period:  # a stall: step once, at the newest boundary
                self.periods_skipped += current - self.period
                self.period = current
                boundary = self.clock.deadline_ns(current * self.n)
            self.step_late_max_ns = max(self.step_late_max_ns, now - boundary)
            # the first tick that starts after now: the one that can see what this step publishes
            take_tick = -(-(now - self.clock.t0_ns) * self.clock.tick_hz // 1_000_000_000)
            self.step_period(self.period, max(take_tick, self.period * self.n))
            self.period += 1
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
        """Sleep until the next thing due: the sensor frame, the period boundary, or room for
        a partial write. Not woken by arriving bytes: commands are only taken at the boundary,
        and the OS buffers them until then (a period at 115200 bps is 144 bytes; a tty holds
        4 KiB). Waking on every burst the line delivers (up to one per 0.5 ms from the relay)
        would take the GIL from the tick that often; measured: six times the wake-ups and
        twice the tick overruns."""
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
        if due > now:
            time.sleep((due - now) / 1e9)

    # ---- receive ----------------------------------------------------------------------
    def receive(self) -> None:
        read = self.transport.read
        for _ in range(READS_PER_WAKE):
            data = read(4096)
            if not data:
                return
            self._inbox.extend(self.receiver.feed_messages(data))

    # ---- transmit ---------------------------------------------------------------------
    def send_sensor_frames(self) -> None:
        while (item := self.tap.pop()) is not None:
            first_tick, counts = item
            seq, credit, ack = self.session.header(len(self._inbox))
            frame = cat.SensorFrame(tick=first_tick & 0xFFFFFFFF, counts=counts)
            wire = self.codec.encode(frame, seq, credit, ack)
            self._send(wire, urgent=True)
            self._last_sensor_tick = first_tick
            self.sensor_frames_sent += 1
            if not self.session.safe:
                self.sensor_frames_in_session += 1

    # ---- the period boundary ----------------------------------------------------------
    def step_period(self, period: int, take_tick: int | None = None) -> None:
        """The period boundary: take the command frames, supervise, answer, publish.
        `take_tick`: the first tick that can see what this step publishes (the boundary's,
        period · N, on a virtual clock; later when the link thread steps late)."""
        received, self._inbox = self._inbox, []
        window = self.cfg.link.credit_window
        if len(received) > window:
            self.credit_exceeded += len(received) - window
        for out in self.session.step(period, received):
            self._send(self.codec.encode(out.message, out.seq, out.credit, out.ack))
        if period % self.cfg.link.status_periods == 0 and not self.session.safe:
            seq, credit, ack = self.session.header()
            self._send(self.codec.encode(self._status(period), seq, credit, ack))
            self.status_sent += 1
        self._measure_latency(period, period * self.n if take_tick is None else take_tick)
        self._guard_overruns(period)
        self._publish()
        self.periods_stepped += 1
        if self.log is not None:
            self._log_period(period)

    def _measure_latency(self, period: int, take_tick: int) -> None:
        """One loop-latency sample for a period that took a new sensor-dependent command: of
        the freshest sensor frame among those it took."""
        session, newest = self.session, None
        for kind in SENSOR_DEPENDENT:
            message = session.commanded.get(kind)
            if message is not None and message is not self._latency_seen.get(kind):
                self._latency_seen[kind] = message
                frame = session.computed_from[kind]
                newest = frame if newest is None else max(newest, frame)
        if newest is not None:
            self.latency.taken(take_tick, period, newest)

    def _guard_overruns(self, period: int) -> None:
        """`llc.overrun_limit`: over the last second (a ring of per-period overrun counts),
        more late ticks than the limit allows ends the session (valves safe at the next tick,
        `_publish`) and refuses new ones until the rate is back under half the limit: an LLC
        that cannot keep its ticks must not drive duties that arrive late and stale."""
        limit = self.cfg.llc.overrun_limit
        if limit <= 0.0:
            return
        total = self.overrun_count()
        ring, k = self._overrun_ring, period % len(self._overrun_ring)
        self._overrun_window += (total - self._overrun_total) - ring[k]
        ring[k] = total - self._overrun_total
        self._overrun_total = total
        ticks = len(ring) * self.n
        session = self.session
        if session.refuse_sessions is None:
            if self._overrun_window > limit * ticks:
                self.overrun_trips += 1
                share = 100.0 * self._overrun_window / ticks
                reason = (f"LLC overrunning: {share:.0f} % of the last second's ticks late (limit "
                          f"{100 * limit:.0f} %); valves safe, no session until it recovers")
                session.drop(reason)
                session.refuse_sessions = reason
                if self.log is not None:
                    self.log.recorder.event(self.log_time(self.time_ns()), "error", reason)
        elif self._overrun_window <= 0.5 * limit * ticks:
            session.refuse_sessions = None
            if self.log is not None:
                self.log.recorder.event(self.log_time(self.time_ns()), "info",
                                        "LLC ticks on time again: sessions accepted")

    def _log_period(self, period: int) -> None:
        """State changes as events, and the status record every `link.status_periods`."""
        assert self.log is not None
        rec, now = self.log.recorder, self.log_time(self.time_ns())
        if isinstance(self.law, CommandedLaw):
            faults = self.law.spring.faults
            for joint, code in enumerate(faults):
                if code != self._logged_faults[joint]:
                    jc = self.cfg.robot.joints[joint]
                    name = jc.name
                    if code:
                        counts = self.loop.scheduler.raw[jc.pot_channel]
                        rec.event(now, "error", f"joint {name} disabled: {JOINT_FAULTS.get(code, code)} "
                                                f"(pot counts {counts})")
                    else:
                        rec.event(now, "info", f"joint {name}: fault cleared")
                    self._logged_faults[joint] = code
        state = self.session.state
        if state != self._last_state:
            level = "warning" if state == LinkState.LINK_LOST else "info"
            rec.event(now, level, f"link {LinkState(self._last_state).name.lower()} -> "
                                  f"{LinkState(state).name.lower()} at period {period}"
                                  f"{' (watchdog: valves safe)' if state == LinkState.LINK_LOST else ''}")
            self._last_state = state
        if period % self.cfg.link.status_periods == 0:
            hist = self.loop.histogram
            rec.status(now, {
                "tick": period * self.n, "overruns": hist.overruns,
                "late_p50_us": hist.percentile_ns(0.5) / 1000.0,
                "late_p99_us": hist.percentile_ns(0.99) / 1000.0,
                "late_max_us": hist.max_ns / 1000.0, "frames_dropped": self.loop.scheduler.frames.dropped,
                "law_runs": self.loop.scheduler.counters.law_runs,
                "bad_duty": self.loop.scheduler.counters.bad_duty,
                "link": {**dataclasses.asdict(self.session.counters), **self.receiver.counters(),
                         **self.writer.counters()},
                "log_dropped": self.log.sink.dropped,
                "estop": self.estopped,
                "loop_latency_ms": self.latency.ms(self.latency.last_ticks),
                "command_age": self.latency.last_age,
                # the whole lateness histogram once a second (it costs ~0.1 ms of the GIL)
                **({"late_histogram": {"edges_us": list(LATE_EDGES_US),
                                       "counts": hist.bucket_counts(LATE_EDGES_US)}}
                   if period % (self.cfg.link.status_periods * 10) == 0 else {}),
            })

    def _reset_modes(self) -> None:
        """A new session: a new HLC enables what it wants and sets its own gains (called before
        the frames after its HELLO, so an ENABLE in the same batch applies)."""
        n = len(self.modes)
        self.modes = [cat.MODE_DISABLED] * n
        self.gains = [(0.0, 0.0, 0.0)] * n

    def _publish(self) -> None:
        session = self.session
        if session.safe or self.estopped:  # an e-stop: no command reaches the law until released
            self.modes = [cat.MODE_DISABLED] * len(self.modes)
            if self._published is not None:
                self.law.publish_safe()  # also drops the foot forces' feed-forward
                self._published = None
                if not self.estopped:
                    # the watchdog (or a session ended): every valve off at the next tick, not
                    # at each joint's next period start up to a PWM period later
                    self.loop.scheduler.estop()
            self._forces_seen = None
            return
        if self.loop.scheduler.estop_requested:
            # a session again and no ESTOP engaged, so the stop was the watchdog's: re-arm (the
            # laws, all disabled now, drive once the HLC enables them)
            self.loop.scheduler.release()
        if isinstance(self.law, CommandedLaw):
            self._feed_background(self.law, session.commanded.get(cat.FootForces))
        duty = session.commanded.get(cat.DutyCycles)
        setpoints = session.commanded.get(cat.JointSetpoints) if self.positional else None
        coactivation = tuple(self.law.coactivation) if isinstance(self.law, CommandedLaw) else ()
        key = (duty, setpoints, tuple(self.modes), tuple(self.gains), coactivation)
        if key == self._published and self.law.snapshot is not None:
            return
        if duty is not None and (self._published is None or duty is not self._published[0]):
            self.duty_updates += 1
        self._published = key
        duties = duty.duty if isinstance(duty, cat.DutyCycles) else None
        self.law.publish(duties, self.open_loop)
        if isinstance(self.law, CommandedLaw):
            self.law.publish_position(self.modes, self._setpoints(setpoints), self.gains)

    def _feed_background(self, law: CommandedLaw, forces: object) -> None:
        """Once per period: the newest FOOT_FORCES to the background work (validated there: a
        refused one is counted and logged, and the previous forces stay), then the background
        step at the latest pot readings (Jacobians, moment arms, -J^T F for the tick)."""
        if forces is not self._forces_seen:
            self._forces_seen = forces
            if isinstance(forces, cat.FootForces):
                try:
                    law.set_foot_forces(forces.force)
                    self.foot_force_updates += 1
                except ValueError as exc:
                    self.foot_forces_refused += 1
                    if self.log is not None:
                        self.log.recorder.event(self.log_time(self.time_ns()), "error",
                                                f"FOOT_FORCES refused: {exc}")
        law.step_background(self.loop.scheduler.raw)

    @property
    def open_loop(self) -> list[bool]:
        """Which joints are in open-loop duty mode (what `OpenLoopDuty.publish` takes)."""
        return [mode == cat.MODE_OPEN_LOOP for mode in self.modes]

    def _param_changed(self, name: str, old: float, new: float) -> None:
        if self.log is not None:
            now = self.log_time(self.time_ns())
            self.log.recorder.event(now, "info", f"parameter {name}: {old:g} -> {new:g}")

    def _setpoints(self, message: object) -> list[float]:
        """Set-points (rad) of every joint: JOINT_SETPOINTS' 12-bit fractions of each range,
        or where none has come yet, the angle the joint had when it entered position mode."""
        if not isinstance(message, cat.JointSetpoints):
            return list(self.hold)
        return [j.min_rad + (j.max_rad - j.min_rad) * pos / 4095.0
                for j, pos in zip(self.cfg.robot.joints, message.position, strict=True)]

    def _angle_now(self, joint: int) -> float:
        """Joint `joint`'s angle from its pot's latest count (the scheduler's raw samples),
        clipped into its range: the pots read beyond the stops (`robot.adc.pot_margin_rad`), and
        a set-point must not (the law refuses one, which would take the daemon down)."""
        jc = self.cfg.robot.joints[joint]
        adc = self.cfg.robot.adc
        q = jc.angle_of_counts(self.loop.scheduler.raw[jc.pot_channel], adc.bits, adc.pot_margin_rad)
        return min(max(q, jc.min_rad), jc.max_rad)

    def _estop(self, message: cat.Estop) -> cat.TxnResult:
        """ESTOP engage: the scheduler stops every valve (from the next tick it starts, at the
        latest the second: `TickScheduler.estop` says why that holds while the tick thread runs
        concurrently), every joint goes to disabled, and it latches: a new session does not
        clear it, only ESTOP release does. Release re-arms the scheduler and leaves every joint
        disabled: the HLC must ENABLE again. Both are idempotent (answered ok again)."""
        engage = message.engage == cat.ESTOP_ENGAGE
        if engage:
            self.loop.scheduler.estop()  # first: the valves, before any bookkeeping
            self.modes = [cat.MODE_DISABLED] * len(self.modes)
            self.law.publish_safe()
            self._published = None
        elif self.estopped:
            self.loop.scheduler.release()
        if engage != self.estopped and self.log is not None:
            what = ("e-stop engaged by HLC: every valve de-energized, every joint disabled" if engage
                    else "e-stop released by HLC: every joint disabled until ENABLE")
            self.log.recorder.event(self.log_time(self.time_ns()), "error" if engage else "warning", what)
        self.estopped = engage
        return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)

    def transaction(self, message: object) -> cat.TxnResult | cat.ParamValue:
        """The session's transaction handler. ENABLE takes every mode when the law is the
        `CommandedLaw` (disabled and open-loop only with the bare open-loop law); GAINS sets
        a joint's (or all joints') stiffness, damping and feed-forward; parameters are not
        implemented yet. ESTOP (`_estop`) overrides all of it: while it is engaged ENABLE of
        any mode but disabled is refused (STATUS_ESTOPPED), and GAINS, parameters and the
        latest-value commands are kept but reach no valve (`_publish` keeps the law safe)."""
        if isinstance(message, cat.Estop):
            return self._estop(message)
        if isinstance(message, cat.Enable):
            if self.estopped and message.mode != cat.MODE_DISABLED:
                return cat.TxnResult(txn=message.txn, status=cat.STATUS_ESTOPPED)
            joints = len(self.modes)
            if message.joint_mask >> joints:
                return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNKNOWN_JOINT)
            allowed = (cat.MODE_DISABLED, cat.MODE_OPEN_LOOP, *(POSITION_MODES if self.positional else ()))
            if message.mode not in allowed:
                return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNSUPPORTED)
            for joint in range(joints):
                if message.joint_mask >> joint & 1:
                    old, new = self.modes[joint], message.mode
                    if self.log is not None and new != old:
                        name = self.cfg.robot.joints[joint].name
                        self.log.recorder.event(self.log_time(self.time_ns()), "info",
                                                f"parameter {name}.mode: {_MODE[old]} -> {_MODE[new]}")
                    if new in POSITION_MODES and old not in POSITION_MODES:
                        assert isinstance(self.law, CommandedLaw)
                        self.hold[joint] = self._angle_now(joint)
                        self.law.enter_position(joint)
                    self.modes[joint] = new
            return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)
        if isinstance(message, cat.Gains):
            if not isinstance(self.law, CommandedLaw):
                return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNSUPPORTED)
            spring = self.law.spring
            if not (0.0 <= message.stiffness <= spring.max_stiffness and 0.0 <= message.damping
                    <= spring.max_damping and abs(message.feedforward) <= spring.max_torque):
                return cat.TxnResult(txn=message.txn, status=cat.STATUS_OUT_OF_RANGE)
            targets = range(len(self.gains)) if message.joint == cat.JOINT_ALL else [message.joint]
            if message.joint != cat.JOINT_ALL and not 0 <= message.joint < len(self.gains):
                return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNKNOWN_JOINT)
            for joint in targets:
                before = self.gains[joint]
                self.gains[joint] = (message.stiffness, message.damping, message.feedforward)
                if self.log is not None and before != self.gains[joint]:
                    name = self.cfg.robot.joints[joint].name
                    self.log.recorder.event(self.log_time(self.time_ns()), "info",
                                            f"parameter {name}.gains: {before} -> {self.gains[joint]}")
            return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)
        if isinstance(message, cat.ParamGet):
            if self.params is None:
                return cat.ParamValue(txn=message.txn, param_id=message.param_id, value=0.0,
                                      status=cat.STATUS_UNKNOWN_PARAM)
            return self.params.get(message)
        if isinstance(message, cat.ParamSet):
            if self.params is None:
                return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNSUPPORTED)
            return self.params.set(message)
        raise TypeError(f"not a transaction: {type(message).__name__}")

    def _status(self, period: int) -> cat.LlcStatus:
        """LLC_STATUS, mapped as protocol.lockstep._status plus the loop's real figures."""
        hist = self.loop.histogram
        counters, rx = self.session.counters, self.decoder
        faults = 0
        if hist.overruns != self._last_overruns:
            faults |= cat.FAULT_OVERRUN
            self._last_overruns = hist.overruns
        drops = self.tap.dropped + self.writer.frames_dropped
        if drops != self._last_drops:
            faults |= cat.FAULT_TX_OVERFLOW
            self._last_drops = drops
        if self.credit_exceeded:
            faults |= cat.FAULT_CREDIT
        if isinstance(self.law, CommandedLaw) and any(self.law.spring.faults):
            faults |= cat.FAULT_SENSOR_RANGE  # a joint the spring law disabled for its sensor
        if self.estopped:
            faults |= cat.FAULT_ESTOP  # for as long as it is engaged
        p99_us = min(hist.percentile_ns(0.99) / 1000.0, 65000.0)  # F16 tops out at 65504
        m32 = 0xFFFFFFFF
        return cat.LlcStatus(
            tick=period * self.n, overruns=hist.overruns & m32, late_max_us=(hist.max_ns // 1000) & m32,
            late_p99_us=p99_us, frames_good=counters.frames_in & m32, crc_failures=rx.crc_failures & m32,
            bytes_discarded=rx.bytes_discarded & m32, seq_gaps=counters.seq_gaps & m32,
            credit_stalls=self.credit_exceeded & m32, retransmissions=counters.txn_duplicates & m32,
            faults=faults, state=int(self.session.state),
        )


JOINT_FAULTS = {FAULT_RAIL_LOW: "pot at 0 counts (broken, or saturated low)",
                FAULT_RAIL_HIGH: "pot at full scale (saturated)", FAULT_JUMP: "pot jumped (slipped)",
                FAULT_NUMERIC: "law gave no finite duty"}
_MODE = {cat.MODE_DISABLED: "disabled", cat.MODE_OPEN_LOOP: "open-loop", cat.MODE_POSITION: "position",
         cat.MODE_POSITION_FF: "position+ff"}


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
    """Frames are for the logger (issue 5); until then the loop releases them at once."""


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
        self.law = CommandedLaw.from_config(cfg)
        self.scheduler = TickScheduler.from_config(cfg, self.law)
        n = self.scheduler.n
        sampling = [slot for slot in range(n) if self.scheduler.channels(slot)]
        # the hook runs after the frame's last sample; a table that samples nothing sends at slot 0
        self.sensor_slot = max(sampling) if sampling else 0
        self.tap = SensorTap(self.scheduler.raw, self.sensor_slot)
        self.loop = TickLoop(self.scheduler, hal, self.clock, on_slot=(self.sensor_slot, self.tap))
        self.session_id = session_id
        # the writers stay off the tick's CPU (realtime.cpu), where they would preempt it
        from mcaplog.recorders import writer_cpus  # (before the real-time setup pins anything)

        cpus = writer_cpus((cfg.realtime.cpu,) if cfg.realtime.cpu >= 0 else ())
        self.log = (open_llc_log(log_dir, cfg, hal, self.scheduler.frames, "realtime", writer_cpus=cpus,
                                 live_port=live_port, curves=self.law.spring.curves)
                    if log_dir is not None or live_port is not None else None)
        self.link = LlcLink(cfg, transport, self.law, self.tap, self.loop, self.clock, session_id=session_id,
                            log=self.log)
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
                if setup is not None:
                    setup.restore()
                self.scheduler.estop()
                self.hal.close()  # every valve de-energized, now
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
        link, session = self.link, self.session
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
            "late_max_us": round(hist.max_ns / 1000.0, 1),
            "late_p99_us": round(hist.percentile_ns(0.99) / 1000.0, 1),
            "sensor_slot": self.sensor_slot,
            "t0_monotonic_ns": self.clock.t0_ns,
            "sensor_frames_sent": link.sensor_frames_sent,
            "sensor_frames_sent_in_session": link.sensor_frames_in_session,
            "sensor_frames_dropped": self.tap.dropped,
            "status_sent": link.status_sent,
            "frames_in": session.counters.frames_in,
            "handshakes": session.counters.handshakes,
            "watchdog_trips": session.counters.link_lost,
            "overrun_trips": link.overrun_trips,
            "duty_updates": link.duty_updates,
            "joints_open_loop": sum(link.open_loop),
            "joints_position": sum(m in POSITION_MODES for m in link.modes),
            "joint_faults": {self.cfg.robot.joints[j].name: int(code)
                             for j, code in enumerate(self.law.spring.faults) if code},
            "foot_force_updates": link.foot_force_updates,
            "foot_forces_refused": link.foot_forces_refused,
            "estop_engaged": link.estopped,
            "final_state": state.name.lower(),
            "valves_safe_at_end": self.hal.last_mask == 0 and self.scheduler.output == 0,
            "periods_stepped": link.periods_stepped,
            "link_passes": link.passes,
            "periods_skipped": link.periods_skipped,
            "step_late_max_us": round(link.step_late_max_ns / 1000.0, 1),
            "credit_exceeded": link.credit_exceeded,
            "stale_commands": session.counters.stale_commands,
            **link.latency.summary(),
            "link": dataclasses.asdict(session.counters),
            "decoder": self.link.receiver.counters(),  # with the authentication counters when on
            "writer": link.writer.counters(),
            "transport": self.transport.counters(),
            "law_runs": self.scheduler.counters.law_runs,
            "law_errors": self.scheduler.counters.law_errors,
            "rt": {step.name: step.applied for step in (*self.steps, *link.rt_steps)},
            "rt_detail": {step.name: step.detail for step in (*self.steps, *link.rt_steps)},
        }
