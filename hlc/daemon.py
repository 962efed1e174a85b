"""The HLC daemon's core (`robot3 hlc`): one loop, a period timer, the session, a scenario.

The loop runs on the monotonic clock with a 1/pwm_hz period timer. Between steps it waits in
`select` on the port (short sleeps when the transport has no fd) and decodes what arrives,
noting the arrival time of every sensor frame. Each period: the scenario's commands become
the session's latest-value state, `HlcSession.step(period, frames)` runs, and what it returns
is written (whole frames, never blocking: `protocol.writer.LinkWriter`).

The timer is phase-locked to the LLC: a period is stepped as soon as its sensor frame has
arrived (at most one step per half period), as the lockstep timeline (`timeline.driver`) steps the HLC at the
frame's arrival; without a frame (none yet, or one lost) the timer steps it 1.5 periods after
the last step, then every period. Stepping right after the frame uses the freshest samples
and the credit the frame just advertised; a free-running timer would drift against the
LLC's clock and now and then step twice between two advertisements (a credit stall). The HLC
is not a real-time process; a period missed by more than one is skipped (counted), never
replayed.

Latency without anything extra on the wire: a sensor frame carries the LLC's first tick of
the frame, and LLC and HLC on one machine share CLOCK_MONOTONIC (`time.perf_counter_ns`).
The daemon records, per frame, `arrival_ns - tick * tick_ns`: the LLC's clock origin plus
the latency. Subtracting the origin the LLC reports (`t0_monotonic_ns`) and the sampling
slot gives the latency from the tick that sampled the frame's last channel (`robot3 sim`
does that). On its own the HLC reports what needs no shared clock: frames received against
the ticks it saw, and inter-arrival jitter.
"""

from __future__ import annotations

import dataclasses
import signal
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import TYPE_CHECKING, Any

from config.schema import Robot3Config
from hlc.node import HlcNode
from hlc.scenarios import Scenario
from protocol import catalog as cat
from protocol.codec import Frame
from protocol.recent import RecentValues
from protocol.session import LinkState, Transaction
from protocol.tap import TappedReceiver, wire_header
from protocol.transport import Transport
from protocol.wire import Receiver, link_codec
from protocol.writer import LinkWriter, wait_readable

TimeNs = Callable[[], int]
if TYPE_CHECKING:
    from mcaplog.recorders import HlcRecorder
SAMPLES = 1 << 17  # per-frame figures kept (the newest ~27 minutes at 80 Hz): bounded memory
READS_PER_WAKE = 16


class SensorStats:
    """Per sensor frame: arrival minus the LLC tick time, and inter-arrival jitter."""

    def __init__(self, tick_hz: int, ticks_per_period: int) -> None:
        self.tick_hz = tick_hz
        self.n = ticks_per_period
        self.period_ns = ticks_per_period * 1_000_000_000 // tick_hz
        self.received = 0
        self.out_of_order = 0
        self.first_tick: int | None = None
        self.last_tick: int | None = None
        self._last_arrival = 0
        self.offsets_ns = RecentValues(SAMPLES)
        self.jitter_ns = RecentValues(SAMPLES)  # |inter-arrival - period|

    def arrived(self, tick32: int, now_ns: int) -> None:
        last = self.last_tick
        # unwrap the 32-bit tick (6.2 days at 8 kHz) against the newest one seen
        tick = tick32 if last is None else last + ((tick32 - last + (1 << 31)) % (1 << 32)) - (1 << 31)
        self.received += 1
        if last is not None and tick <= last:
            self.out_of_order += 1
            return
        if last is not None and tick - last == self.n:
            self.jitter_ns.append(abs(now_ns - self._last_arrival - self.period_ns))
        if self.first_tick is None:
            self.first_tick = tick
        self.last_tick, self._last_arrival = tick, now_ns
        self.offsets_ns.append(now_ns - tick * 1_000_000_000 // self.tick_hz)  # as RealTimeClock

    @property
    def expected(self) -> int:
        if self.first_tick is None or self.last_tick is None:
            return 0
        return (self.last_tick - self.first_tick) // self.n + 1

    def summary(self) -> dict[str, Any]:
        def us(value: int | None) -> float | None:
            return None if value is None else round(value / 1000.0, 1)

        jitter, offsets = self.jitter_ns, self.offsets_ns
        return {
            "sensor_frames_received": self.received,
            "sensor_frames_expected": self.expected,
            "sensor_frames_out_of_order": self.out_of_order,
            "jitter_p50_us": us(jitter.percentile(0.5)),
            "jitter_p99_us": us(jitter.percentile(0.99)),
            "jitter_max_us": us(jitter.max()),
            "arrival_offset_ns": {
                "min": offsets.min(), "p50": offsets.percentile(0.5),
                "p99": offsets.percentile(0.99), "max": offsets.max(),
            },
        }


def fault_names(bits: int) -> str:
    """LLC_STATUS fault bits as words (catalog FAULT_BITS), comma separated."""
    return ", ".join(name for bit, name in cat.FAULT_BITS.items() if bits & (1 << bit))


class HlcDaemon:
    """The whole HLC side of the link. The shell opens the port, calls `run`, closes the port."""

    def __init__(self, cfg: Robot3Config, transport: Transport, scenario: Scenario, *,
                 session_id: int, time_ns: TimeNs = time.perf_counter_ns,
                 recorder: HlcRecorder | None = None, log_time: TimeNs = time.time_ns) -> None:
        self.cfg = cfg
        self.recorder = recorder  # the log (mcaplog.recorders), if any
        self.log_time = log_time  # Unix ns for log records: the wall clock, or a simulation's
        self.transport = transport
        self.scenario = scenario
        self.time_ns = time_ns
        self.node = HlcNode(cfg, scenario, session_id)  # the per-period logic; this is its shell
        self.session = self.node.session
        self.session_id = session_id
        self.codec = link_codec(cfg.link, cat.ROLE_HLC)  # plain, or authenticated with a key file
        self.receiver: Receiver = self.codec.receiver()
        if recorder is not None:  # every frame that arrives, with its fate, for the log
            self.receiver = TappedReceiver(self.receiver, self._received_frame)
        self.decoder = self.receiver.decoder  # the byte-level counters
        # at most about one period of downlink in the backlog: older commands are superseded
        per_period = cfg.link.baud // 10 // cfg.llc.pwm_hz
        self.writer = LinkWriter(transport, max_backlog=max(256, per_period))
        self.period_ns = cfg.llc.ticks_per_period * 1_000_000_000 // cfg.llc.tick_hz
        self.sensors = SensorStats(cfg.llc.tick_hz, cfg.llc.ticks_per_period)
        self.periods = 0
        self.periods_skipped = 0
        self.interrupted = False
        self.wall_s = 0.0
        self._stop = False
        self.on_period: Callable[[int], None] | None = None  # after each step (the status line)
        self._inbox: list[tuple[Frame, cat.Message]] = []
        self._sensor_pending = False  # a sensor frame arrived since the last step
        # e-stop requests from signal handlers (True engage, False release), taken by `step`:
        # deque.append and popleft are atomic, so a request is never lost or half-seen
        self._estop_requests: deque[bool] = deque()
        self._faults_logged = 0
        self._recoveries_logged = 0

    def request_stop(self) -> None:
        """End the loop at its next pass (from a signal handler or another thread); nothing
        is sent after that."""
        self.interrupted = True
        self._stop = True

    def estop(self, engage: bool = True, reenable: bool = False) -> Transaction:
        """Send ESTOP engage (every valve de-energized at the LLC, every joint disabled,
        latched across sessions) or release, through the session's transactions: urgent, so it
        goes before anything queued (behind only a txn in flight), acknowledged and
        retransmitted like ENABLE. A release leaves every joint disabled; `reenable` then
        submits the scenario's session transactions again (its ENABLE), as a new session
        would. Call it from the loop's thread (or between steps); a signal handler calls
        `request_estop`."""
        t = self.node.estop(engage, reenable)
        if self.recorder is not None:
            self.recorder.event(self.log_time(), "error" if engage else "warning",
                                f"e-stop {'engage' if engage else 'release'} sent to the LLC (txn {t.txn})")
        return t

    def request_estop(self, engage: bool = True) -> None:
        """Ask for an e-stop engage or release (with the scenario's ENABLE again) from a signal
        handler or another thread: taken at the start of the next step (within a period)."""
        self._estop_requests.append(engage)

    @contextmanager
    def estop_on_signals(self) -> Iterator[None]:
        """SIGUSR1: e-stop engage; SIGUSR2: release and the scenario's ENABLE again (`robot3
        hlc`). Main thread only (Python's rule for signal handlers)."""
        def engage(signum: int, frame: FrameType | None) -> None:
            self.request_estop(True)

        def release(signum: int, frame: FrameType | None) -> None:
            self.request_estop(False)

        previous = {signal.SIGUSR1: signal.signal(signal.SIGUSR1, engage),
                    signal.SIGUSR2: signal.signal(signal.SIGUSR2, release)}
        try:
            yield
        finally:
            for sig, old in previous.items():
                signal.signal(sig, old)

    def run(self, duration_s: float | None = None) -> dict[str, Any]:
        clock, period_ns = self.time_ns, self.period_ns
        t0 = clock()
        end = None if duration_s is None else t0 + round(duration_s * 1e9)
        next_step = t0  # the timer: the first period starts now
        last_step = t0 - period_ns
        period = 0
        while not self._stop:
            now = clock()
            if end is not None and now >= end:
                break
            self.receive()
            now = clock()
            fresh = self._sensor_pending and now - last_step >= period_ns // 2
            if fresh or now >= next_step:
                if fresh:
                    # Phase-locked to the sensor stream, as the lockstep timeline: step right after
                    # the frame (fresh data, and the credit it just advertised); the timer only
                    # covers a lost frame, half a period after the next one was due.
                    next_step = now + period_ns + period_ns // 2
                else:
                    next_step += period_ns
                    if next_step <= now:  # stalled for more than a period: skip, never replay
                        skipped = (now - next_step) // period_ns + 1
                        self.periods_skipped += skipped
                        next_step += skipped * period_ns
                self._sensor_pending = False
                last_step = now
                self.step(period)
                if self.on_period is not None:
                    self.on_period(period)
                period += 1
            self.writer.flush()
            until = next_step if end is None else min(next_step, end)
            if self.writer.pending_bytes:
                until = min(until, now + 1_000_000)
            wait_readable(self.transport, (until - clock()) / 1e9)
        self.wall_s = (clock() - t0) / 1e9
        return self.summary()

    def receive(self) -> None:
        read, stats = self.transport.read, self.sensors
        for _ in range(READS_PER_WAKE):
            data = read(4096)
            if not data:
                return
            now = self.time_ns()  # the frames completed by these bytes are decoded now
            got = self.receiver.feed_messages(data)
            for _, message in got:
                if isinstance(message, cat.SensorFrame):
                    stats.arrived(message.tick, now)
                    self._sensor_pending = True
            self._inbox.extend(got)

    def step(self, period: int) -> None:
        """One period of the node on the frames that arrived; write and log what it returns."""
        while self._estop_requests:  # first: before the scenario's commands of this period
            engage = self._estop_requests.popleft()
            self.estop(engage, reenable=not engage)
        received, self._inbox = self._inbox, []
        before = self.session.state
        out = self.node.step(period, received)
        rec = self.recorder
        for frame in out:
            wire = self.codec.encode(frame.message, frame.seq, frame.credit, frame.ack)
            self.writer.send(wire)
            if rec is not None:
                now = self.log_time()
                rec.link_frame(now, 1, wire, "sent", *wire_header(wire))
                rec.command(now, period, frame.message)
        if rec is not None:
            self._log_period(period, before)
        self.periods += 1

    def _received_frame(self, raw: bytes, result: str, msg_type: int, seq: int) -> None:
        assert self.recorder is not None
        self.recorder.link_frame(self.log_time(), 0, raw, result, msg_type, seq)

    def _log_period(self, period: int, before: int) -> None:
        assert self.recorder is not None
        rec, now, state = self.recorder, self.log_time(), self.session.state
        if state != before:
            level = "warning" if state == LinkState.LINK_LOST else "info"
            rec.event(now, level, f"link {LinkState(before).name.lower()} -> {LinkState(state).name.lower()} "
                                  f"at period {period}")
        faults = self.node.llc_faults  # the LLC's, as its newest status says them
        if faults != self._faults_logged:
            raised, cleared = faults & ~self._faults_logged, self._faults_logged & ~faults
            if raised:
                rec.event(now, "error", f"LLC reports: {fault_names(raised)} (period {period})")
            if cleared:
                rec.event(now, "info", f"LLC no longer reports: {fault_names(cleared)} (period {period})")
            self._faults_logged = faults
        recoveries = getattr(self.scenario, "recoveries", ())
        while self._recoveries_logged < len(recoveries):
            rec.event(now, "warning", recoveries[self._recoveries_logged]["note"])
            self._recoveries_logged += 1
        records = getattr(self.scenario, "records", None)  # a scenario's own topics (teleop's /hlc/cmd_vel)
        if callable(records):
            for topic, body in records(period):
                rec.json(topic, now, body)
        plan = getattr(self.scenario, "plan", None)  # the state record last: it closes the step's records
        rec.state(now, {
            "period": period, "scenario": self.scenario.name, "link_state": LinkState(state).name.lower(),
            "sensor_frames": self.sensors.received,
            "last_first_tick": -1 if self.sensors.last_tick is None else self.sensors.last_tick,
            "plan": plan(period) if callable(plan) else {},
        })
        rec.sink.pump()

    def summary(self) -> dict[str, Any]:
        c = self.session.counters
        return {
            "role": "hlc",
            "scenario": self.scenario.name,
            "port": self.transport.name,
            "interrupted": self.interrupted,
            "wall_seconds": round(self.wall_s, 3),
            "periods": self.periods,
            "periods_skipped": self.periods_skipped,
            "command_periods": self.node.command_periods,
            "handshakes": c.handshakes,
            "link_lost": c.link_lost,
            "final_state": LinkState(self.session.state).name.lower(),
            "txn_ok": c.txn_ok,
            "txn_failed": c.txn_failed,
            "txn_pending": len(self.session.transactions),
            "estops": [{"engage": engage, "status": t.status} for engage, t in self.node.estops],
            "llc_faults_seen": fault_names(seen).split(", ") if (seen := self.node.llc_faults_seen) else [],
            # each re-entry of the scenario after a lost session (`hlc.posture_scenarios`)
            "recoveries": list(getattr(self.scenario, "recoveries", ())),
            "frames_in": c.frames_in,
            **self.sensors.summary(),
            "link": dataclasses.asdict(c),
            "decoder": self.receiver.counters(),
            "writer": self.writer.counters(),
            "transport": self.transport.counters(),
        }
