"""The LLC node: the LLC's per-period logic around the tick loop, pure — ingest, supervise, emit.

- `boundary(period, tick, received)` at each PWM period boundary: the session takes the
  command frames, the watchdog and the overrun guard (`llc.supervisor`) supervise, LLC_STATUS
  is due every `link.status_periods`, the commanded values are published to the law; returns
  the frames to send.
- `ingest(period, tick, received)` between boundaries: command frames taken as they arrive
  (the loop's commands land just before or after a boundary; waiting for it would cost up to
  a period). Each joint's law still reads them at its own period start.
- `sensor_frame(first_tick, counts)`: the sensor frame the tap captured, with its header.

What a hand-off changes for the tick — the law's commands, the background table, a joint's
fresh start, a parameter, the valves' stop — is staged and committed once, at its end
(`llc.commits`): the tick adopts it whole at the start of a step, and the shell learns at which
(`last_commit`, `Commits.adopted_at`), which is what a replay repeats. What the hand-off reads
of the pots (the background step, the set-point a joint holds when enabled) comes from one
sensor frame the node sent (`sensor`: the newest, unless the shell names another), never from
the live samples, which a real-time tick changes while the node runs.

Transactions are the `CommandHandler`'s (`llc.commands`). The node reads the tick loop's
figures and does no I/O. Its shell (the daemon's link thread, the lockstep timeline, the
replay) reads and writes the line and hands the node's log records to the log (`NodeLog`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, Protocol

from config.schema import Robot3Config
from llc.commands import CommandHandler
from llc.control.commanded import CommandedLaw
from llc.control.joint_law import FAULT_JUMP, FAULT_NUMERIC, FAULT_RAIL_HIGH, FAULT_RAIL_LOW
from llc.latency import LATE_EDGES_US
from llc.laws import OpenLoopDuty
from llc.loop_latency import LoopLatency
from llc.runner import TickLoop
from llc.supervisor import OverrunGuard
from llc.tap import SensorTap
from mcaplog.skips import skip_event
from protocol import catalog as cat
from protocol.codec import Frame
from protocol.freshness import SENSOR_DEPENDENT
from protocol.session import Identity, LinkState, LlcSession, Outgoing
from protocol.setpoints import angle_of

SENSOR_FRAMES_KEPT = 4  # a shell names the newest sent or the one before (a replay's late take)
JOINT_FAULTS = {FAULT_RAIL_LOW: "pot at 0 counts (broken, or saturated low)",
                FAULT_RAIL_HIGH: "pot at full scale (saturated)", FAULT_JUMP: "pot jumped (slipped)",
                FAULT_NUMERIC: "law gave no finite duty"}
Received = list[tuple[Frame, cat.Message]]


class LinkIo(Protocol):
    """What the node reads of its shell's line ends, for LLC_STATUS and the status log."""

    def rx_errors(self) -> tuple[int, int]:
        """(frames that failed their CRC, bytes discarded) by the receiver."""
        ...

    def tx_dropped(self) -> int:
        """Frames the writer dropped (a full line)."""
        ...

    def counters(self) -> dict[str, int]:
        """The receiver's and the writer's counters."""
        ...


class NodeLog(Protocol):
    def event(self, level: str, text: str) -> None: ...

    def status(self, record: dict[str, Any]) -> None: ...


class LlcNode:
    def __init__(self, cfg: Robot3Config, law: OpenLoopDuty | CommandedLaw, loop: TickLoop, tap: SensorTap,
                 io: LinkIo, *, session_id: int = 0, log: NodeLog | None = None) -> None:
        if cfg.robot.adc.channels > cat.CHANNELS:  # the sensor frame has room for so many
            raise ValueError(f"robot.adc.channels {cfg.robot.adc.channels} is more than the sensor "
                             f"frame's {cat.CHANNELS} (protocol.catalog.CHANNELS)")
        self.cfg = cfg
        # the zeros of the frame's channels past the ADC's (robot.adc.channels), made once
        self._frame_pad = (0,) * (cat.CHANNELS - cfg.robot.adc.channels)
        self.law = law
        self.loop = loop
        self.scheduler = loop.scheduler
        self.tap = tap
        self.io = io
        self.log = log
        self.n = cfg.llc.ticks_per_period
        events = log.event if log is not None else _quiet
        self.commits = loop.scheduler.commits
        law.stage_through(self.commits.stage)
        self.commands = CommandHandler(cfg, law, loop.scheduler, events, hand_over=self.commits.stage,
                                       counts=self._pots)
        # HELLO's identity from the same config on both sides (Identity.from_config)
        self.session = LlcSession(cfg.link, Identity.from_config(cfg, session_id), self.commands,
                                  on_session=self.commands.reset)
        # late ticks: those run late and those skipped in a stall (`llc.runner`'s skip policy)
        self.guard = OverrunGuard(cfg.llc.overrun_limit, cfg.llc.pwm_hz, self.n,
                                  lambda: self.loop.histogram.overruns + self.loop.skips.skipped_ticks,
                                  events)
        self.latency = LoopLatency(cfg.llc.tick_hz, self.n, tap.slot)
        self.positional = isinstance(law, CommandedLaw)
        self.periods_stepped = 0
        self.sensor_frames_sent = 0
        self.sensor_frames_in_session = 0
        self.status_sent = 0
        self.credit_exceeded = 0  # command frames beyond the credit window in one period
        self.duty_updates = 0  # distinct DUTY_CYCLES messages applied
        self.foot_force_updates = 0  # distinct FOOT_FORCES handed to the background work
        self.foot_forces_refused = 0  # ... refused (non-finite or beyond the bound: no torque)
        self.arrivals_taken = 0  # ingests between boundaries that took a frame
        self._forces_seen: object = None  # the FOOT_FORCES message last handed over
        self._latency_seen: dict[type, object] = {}  # the command last measured, by type
        self._taken_since_boundary = 0
        self._background_since_boundary = False  # the background step ran at an arrival
        self._published: tuple[object, ...] | None = None
        self._last_overruns = 0
        self._skips_logged = 0  # rows of the loop's SkipLog logged as events
        self._last_drops = 0
        self._logged_faults = [0] * len(cfg.robot.joints)  # the spring law's faults last logged
        self._last_state = self.session.state
        # the last few sensor frames sent (period -> counts), for the hand-offs to read the pots of
        self._sent: dict[int, tuple[int, ...]] = {}
        self.computed_from: int | None = None  # the sensor frame the last hand-off read; None: none
        self.last_commit: int | None = None  # the last hand-off's commit (None: it changed nothing)
        self.sensor_frames_missing = 0  # a shell named a sensor frame no longer kept

    def _pots(self) -> Sequence[int]:
        """The pot counts this hand-off reads: its sensor frame's, or before the first frame
        was sent, the samples as they are."""
        if self.computed_from is None:
            return self.scheduler.raw
        return self._sent[self.computed_from]

    def _begin(self, sensor: int | None) -> None:
        if sensor is not None and sensor not in self._sent:
            self.sensor_frames_missing += 1
            sensor = None
        self.computed_from = max(self._sent) if sensor is None and self._sent else sensor

    def _commit(self) -> None:
        self.last_commit = self.commits.commit()

    # ---- the three entry points -------------------------------------------------------
    def ingest(self, period: int, tick: int, received: Received, sensor: int | None = None) -> list[Outgoing]:
        """Command frames that arrived during `period`, taken at `tick` (the first tick that
        can see what is published now), reading the pots of sensor frame `sensor` (None: the
        newest sent); returns the answers to send."""
        self.last_commit = None
        if not received:
            return []
        self._begin(sensor)
        self._taken_since_boundary += len(received)
        self.arrivals_taken += 1
        self.session.take(period, received, between=True)
        self._measure_latency(period, tick)
        self._publish(boundary=False)
        self._commit()
        return self.session.emit()

    def boundary(self, period: int, tick: int, received: Received,
                 sensor: int | None = None) -> list[Outgoing]:
        """Period `period` begins (`tick`: the first tick that can see what it publishes, the
        boundary's own unless the shell is late; `sensor` as for `ingest`)."""
        session = self.session
        self._begin(sensor)
        taken = self._taken_since_boundary + len(received)
        self._taken_since_boundary = 0
        if taken > self.cfg.link.credit_window:
            self.credit_exceeded += taken - self.cfg.link.credit_window
        session.take(period, received)
        session.supervise(period)
        out = session.emit()
        if period % self.cfg.link.status_periods == 0 and not session.safe:
            seq, credit, ack = session.header()
            out.append(Outgoing(self._status_message(period), seq, credit, ack))
            self.status_sent += 1
        self._measure_latency(period, tick)
        self.guard.check(period, session)
        self._publish(boundary=True)
        self._commit()
        self._background_since_boundary = False
        self.periods_stepped += 1
        if self.log is not None:
            self._log_period(period, self.log)
        return out

    def sensor_frame(self, first_tick: int, counts: tuple[int, ...], queued: int = 0) -> Outgoing:
        """The frame the tap captured, with the session's header (`queued`: command frames
        waiting in the shell for the next boundary: they use up credit)."""
        seq, credit, ack = self.session.header(queued)
        self.sensor_frames_sent += 1
        period = first_tick // self.n
        sent = self._sent
        sent[period] = counts
        while len(sent) > SENSOR_FRAMES_KEPT:  # the oldest out (a dropped frame leaves a gap)
            del sent[min(sent)]
        if not self.session.safe:
            self.sensor_frames_in_session += 1
        if len(counts) < cat.CHANNELS:  # the frame's channels past the ADC's read zero
            counts = counts + self._frame_pad
        return Outgoing(cat.SensorFrame(tick=first_tick & 0xFFFFFFFF, counts=counts), seq, credit, ack)

    # ---- what the transactions set ----------------------------------------------------
    @property
    def modes(self) -> list[int]:
        return self.commands.modes

    @property
    def estopped(self) -> bool:
        return self.commands.estopped

    @property
    def overrun_trips(self) -> int:
        return self.guard.trips

    # ---- measuring, publishing --------------------------------------------------------
    def _measure_latency(self, period: int, tick: int) -> None:
        """One loop-latency sample when a new sensor-dependent command was taken: of the
        freshest sensor frame among those taken."""
        session, newest = self.session, None
        for kind in SENSOR_DEPENDENT:
            message = session.commanded.get(kind)
            if message is not None and message is not self._latency_seen.get(kind):
                self._latency_seen[kind] = message
                frame = session.computed_from[kind]
                newest = frame if newest is None else max(newest, frame)
        if newest is not None:
            self.latency.taken(tick, period, newest)

    def _publish(self, boundary: bool) -> None:
        session, law, commands = self.session, self.law, self.commands
        if session.safe or commands.estopped:  # an e-stop: no command reaches the law until released
            commands.disable_all()
            if self._published is not None:
                law.publish_safe()  # also drops the foot forces' feed-forward
                self._published = None
                if not commands.estopped:
                    # the watchdog (or a session ended): every valve off at the next tick, not
                    # at each joint's next period start up to a PWM period later
                    commands.stop_valves()
            self._forces_seen = None
            return
        if commands.valves_stopped:
            # a session again and no ESTOP engaged, so the stop was the watchdog's: re-arm (the
            # laws, all disabled now, drive once the HLC enables them)
            commands.release_valves()
        if isinstance(law, CommandedLaw):
            self._feed_background(law, session.commanded.get(cat.FootForces), boundary)
        duty = session.commanded.get(cat.DutyCycles)
        setpoints = session.commanded.get(cat.JointSetpoints) if self.positional else None
        coactivation = tuple(law.coactivation) if isinstance(law, CommandedLaw) else ()
        key = (duty, setpoints, tuple(commands.modes), tuple(commands.gains), coactivation)
        if key == self._published and law.latest is not None:
            return
        if duty is not None and (self._published is None or duty is not self._published[0]):
            self.duty_updates += 1
        self._published = key
        duties = duty.duty if isinstance(duty, cat.DutyCycles) else None
        law.publish(duties, commands.open_loop)
        if isinstance(law, CommandedLaw):
            law.publish_position(commands.modes, self._setpoints(setpoints), commands.gains)

    def _feed_background(self, law: CommandedLaw, forces: object, boundary: bool) -> None:
        """The newest FOOT_FORCES to the background work (validated there: a refused one is
        counted and logged, and the previous forces stay), then the background step at the
        hand-off's pot readings (Jacobians, moment arms, -J^T F for the tick): once a period —
        when new forces arrive, or at the boundary of a period in which none did."""
        fresh = forces is not self._forces_seen
        if not fresh and not (boundary and not self._background_since_boundary):
            return
        if fresh:
            self._forces_seen = forces
            if isinstance(forces, cat.FootForces):
                try:
                    law.set_foot_forces(forces.force)
                    self.foot_force_updates += 1
                except ValueError as exc:
                    self.foot_forces_refused += 1
                    if self.log is not None:
                        self.log.event("error", f"FOOT_FORCES refused: {exc}")
        law.step_background(self._pots())
        self._background_since_boundary = not boundary

    def _setpoints(self, message: object) -> list[float]:
        """Set-points (rad) of every joint: JOINT_SETPOINTS' 12-bit fractions of each range,
        or where none has come yet, the angle the joint had when it entered position mode."""
        if not isinstance(message, cat.JointSetpoints):
            return list(self.commands.hold)
        return [angle_of(pos, j.min_rad, j.max_rad)
                for j, pos in zip(self.cfg.robot.joints, message.position, strict=True)]

    # ---- status -----------------------------------------------------------------------
    def _status_message(self, period: int) -> cat.LlcStatus:
        """LLC_STATUS: the loop's lateness, the link's counters, the faults raised since the last."""
        hist = self.loop.histogram
        counters = self.session.counters
        crc_failures, discarded = self.io.rx_errors()
        faults = 0
        if hist.overruns != self._last_overruns:
            faults |= cat.FAULT_OVERRUN
            self._last_overruns = hist.overruns
        drops = self.tap.dropped + self.io.tx_dropped()
        if drops != self._last_drops:
            faults |= cat.FAULT_TX_OVERFLOW
            self._last_drops = drops
        if self.credit_exceeded:
            faults |= cat.FAULT_CREDIT
        if isinstance(self.law, CommandedLaw) and any(self.law.spring.faults):
            faults |= cat.FAULT_SENSOR_RANGE  # a joint the spring law disabled for its sensor
        if self.commands.estopped:
            faults |= cat.FAULT_ESTOP  # for as long as it is engaged
        p99_us = min(hist.percentile_ns(0.99) / 1000.0, 65000.0)  # F16 tops out at 65504
        m32 = 0xFFFFFFFF
        return cat.LlcStatus(
            tick=period * self.n, overruns=hist.overruns & m32, late_max_us=(hist.max_ns // 1000) & m32,
            late_p99_us=p99_us, frames_good=counters.frames_in & m32, crc_failures=crc_failures & m32,
            bytes_discarded=discarded & m32, seq_gaps=counters.seq_gaps & m32,
            credit_stalls=self.credit_exceeded & m32, retransmissions=counters.txn_duplicates & m32,
            faults=faults, state=int(self.session.state),
        )

    def _log_period(self, period: int, log: NodeLog) -> None:
        """State changes as events, and the status record every `link.status_periods`."""
        if isinstance(self.law, CommandedLaw):
            for joint, code in enumerate(self.law.spring.faults):
                if code != self._logged_faults[joint]:
                    jc = self.cfg.robot.joints[joint]
                    if code:
                        counts = self.scheduler.raw[jc.pot_channel]
                        log.event("error", f"joint {jc.name} disabled: {JOINT_FAULTS.get(code, code)} "
                                           f"(pot counts {counts})")
                    else:
                        log.event("info", f"joint {jc.name}: fault cleared")
                    self._logged_faults[joint] = code
        skips = self.loop.skips
        written = skips.written  # once: the tick thread may add a row while these are logged
        if written != self._skips_logged:
            if written - self._skips_logged > skips.capacity:
                log.event("warning", f"{written - self._skips_logged - skips.capacity} stalls "
                                     "not itemised (the skip ring wrapped)")
            for first, count, late_ns in skips.rows(self._skips_logged, written):
                log.event("warning", skip_event(first, count, late_ns))
            self._skips_logged = written
        state = self.session.state
        if state != self._last_state:
            lost = state == LinkState.LINK_LOST
            was, now = LinkState(self._last_state).name.lower(), LinkState(state).name.lower()
            log.event("warning" if lost else "info", f"link {was} -> {now} at period {period}"
                                                     f"{' (watchdog: valves safe)' if lost else ''}")
            self._last_state = state
        if period % self.cfg.link.status_periods == 0:
            hist, latency = self.loop.histogram, self.latency
            log.status({
                "tick": period * self.n, "overruns": hist.overruns,
                "skipped_ticks": self.loop.skips.skipped_ticks, "skip_events": self.loop.skips.written,
                "late_p50_us": hist.percentile_ns(0.5) / 1000.0,
                "late_p99_us": hist.percentile_ns(0.99) / 1000.0,
                "late_max_us": hist.max_ns / 1000.0, "frames_dropped": self.scheduler.frames.dropped,
                "law_runs": self.scheduler.counters.law_runs,
                "bad_duty": self.scheduler.counters.bad_duty,
                "link": {**dataclasses.asdict(self.session.counters), **self.io.counters()},
                "estop": self.commands.estopped,
                **({} if latency.last_age is None else {
                    "loop_latency_ms": latency.ms(latency.last_ticks), "command_age": latency.last_age}),
                # the whole lateness histogram once a second (it costs ~0.1 ms of the GIL)
                **({"late_histogram": {"edges_us": list(LATE_EDGES_US),
                                       "counts": hist.bucket_counts(LATE_EDGES_US)}}
                   if period % (self.cfg.link.status_periods * 10) == 0 else {}),
            })


def _quiet(level: str, text: str) -> None:
    """No log."""
