"""ESTOP: the HLC's emergency stop, above every mode. The message on the wire; the LLC's
latched stop in lockstep over the emulated line (every written and logged valve mask 0 from
at most two ticks after the LLC takes the frame, ENABLE refused, a new HELLO does not clear
it, release and ENABLE again); the HLC's urgent transaction and signals; and the scheduler's
hand-off under a real second thread."""

from __future__ import annotations

import json
import random
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from config import load_config
from config.schema import Robot3Config
from hal.null import NullHal
from hlc.daemon import HlcDaemon
from hlc.scenarios import Command, enable_all
from llc.clock import VirtualClock, VirtualTime
from llc.core import LlcCore
from llc.daemon import LlcLink, LlcLog, open_llc_log
from llc.frames import FrameRecord
from llc.laws import ConstantDuty
from llc.rtclock import RealTimeClock
from llc.scheduler import TickScheduler
from mcaplog.reader import iter_run
from protocol import catalog as cat
from protocol.codec import decode_frame, decode_message, encode, wire_size
from protocol.emulator import EmulatedLine, LineConfig
from protocol.errors import EncodeError
from protocol.session import HlcSession, Identity
from timeline.driver import EmulatedSchedule, Timeline
from timeline.line_ends import LineEnd

CFG = load_config(None, ["llc.hal=null"])
JOINTS = len(CFG.robot.joints)
DUTY = 60


# ---- the message ----------------------------------------------------------------------------

def test_estop_round_trips_through_the_codec() -> None:
    for engage in (cat.ESTOP_ENGAGE, cat.ESTOP_RELEASE):
        msg = cat.Estop(txn=200, engage=engage)
        wire = encode(msg, seq=3, credit=2, ack=7)
        frame = decode_frame(wire)
        assert (frame.type_id, frame.seq, frame.credit, frame.ack) == (28, 3, 2, 7)
        assert frame.payload == bytes([200, engage])
        assert decode_message(frame) == msg
        assert len(wire) == wire_size(msg) == 9
    assert cat.Estop.KIND == cat.Kind.TRANSACTION and cat.Estop.DIRECTION == cat.Direction.DOWN
    with pytest.raises(EncodeError):
        encode(cat.Estop(txn=0, engage=2), seq=0)  # only 0 and 1
    assert cat.STATUSES[cat.STATUS_ESTOPPED].startswith("refused")


# ---- the LLC and the HLC in lockstep --------------------------------------------------------

class MaskLog(NullHal):
    """The null backend, keeping every written mask by tick."""

    def __init__(self, cfg: Robot3Config) -> None:
        super().__init__(cfg.robot.adc.channels, cfg.robot.adc.bits, cfg.robot.valves)
        self.masks: dict[int, int] = {}

    def _do_write(self, tick: int, mask: int) -> None:
        if tick >= 0:
            self.masks[tick] = mask


class OpenLoopAll:
    """Every joint open-loop at DUTY % (ENABLE on every session), DUTY_CYCLES every period."""

    name = "open-loop-all"

    def on_session(self, session: HlcSession) -> None:
        enable_all(session, JOINTS)

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        return [cat.DutyCycles(duty=(DUTY,) * CFG.robot.valves)]


class WatchedLink(LlcLink):
    """The LLC's link shell, noting the tick of the hand-off that took the ESTOP engage and the
    one at which the watchdog ended the session."""

    taken_at: int | None = None
    lost_at: int | None = None

    def _note(self, tick: int, was_estopped: bool, was_safe: bool) -> None:
        if self.node.estopped and not was_estopped:
            self.taken_at = tick
        if self.session.safe and not was_safe and self.lost_at is None:
            self.lost_at = tick

    def step_period(self, period: int, take_tick: int | None = None, sensor: int | None = None) -> None:
        was = self.node.estopped, self.session.safe
        super().step_period(period, take_tick, sensor)
        self._note(period * self.n if take_tick is None else take_tick, *was)

    def take_arrivals(self, period: int, take_tick: int, sensor: int | None = None) -> None:
        was = self.node.estopped, self.session.safe
        super().take_arrivals(period, take_tick, sensor)
        self._note(take_tick, *was)


class PairSchedule(EmulatedSchedule):
    """The lockstep's schedule, with an HLC that can fall silent and a hook before its steps."""

    def __init__(self, pair: Pair, tick_ns: int) -> None:
        super().__init__(pair.up, pair.down, pair.vt, pair.n, tick_ns)
        self.pair = pair

    def hlc_wake(self, period: int) -> int | None:
        return None if self.pair.hlc_silent else super().hlc_wake(period)

    def hlc_feed(self, period: int) -> None:
        self.pair.before_hlc(period)


class Pair:
    """LLC link + scheduler + MaskLog and an HLC daemon over the emulated 115200 bps line on one
    virtual clock: the one timeline of `timeline.lockstep.run_lockstep`, with the HLC at hand."""

    def __init__(self, cfg: Robot3Config = CFG, log_dir: Path | None = None) -> None:
        self.cfg = cfg
        self.vt = VirtualTime()
        self.up = EmulatedLine(LineConfig(baud=cfg.link.baud, seed=1), label="uplink")
        self.down = EmulatedLine(LineConfig(baud=cfg.link.baud, seed=2), label="downlink")
        self.hal = MaskLog(cfg)
        clock = VirtualClock(cfg.llc.tick_hz)
        core = LlcCore.build(cfg, self.hal, clock)
        self.law, self.scheduler, self.loop = core.law, core.scheduler, core.loop
        self.n = self.scheduler.n
        self.log: LlcLog | None = None
        if log_dir is not None:
            self.log = open_llc_log(log_dir, cfg, self.hal, None, "simulated", 0, blocking=True)
        end = LineEnd("llc", self.up, self.down, self.vt)
        self.llc = WatchedLink(cfg, end, core, RealTimeClock(cfg.llc.tick_hz),
                               session_id=0x11C0FFEE, time_ns=self.vt, log=self.log)
        self.hlc_silent = False
        self.before_hlc: Callable[[int], None] = lambda p: None
        self.timeline = Timeline(self.vt, PairSchedule(self, 1_000_000_000 // cfg.llc.tick_hz), llc=self.llc,
                                 loop=self.loop, hlc=self.new_hlc(0x41C0FFEE), consume=self._frame)
        self.logged: dict[int, int] = {}  # tick -> the valve mask the frame records
        self.period = 0
        self.hal.open(clock)
        clock.start()
        if self.log is not None:
            self.log.start(0, 0, "estop test")

    @property
    def hlc(self) -> HlcDaemon:
        assert self.timeline.hlc is not None
        return self.timeline.hlc

    @hlc.setter
    def hlc(self, hlc: HlcDaemon) -> None:
        self.timeline.hlc = hlc

    @property
    def taken_at(self) -> int | None:
        """The tick from which the LLC had taken the ESTOP engage (the first that could see it)."""
        return self.llc.taken_at

    def new_hlc(self, session_id: int) -> HlcDaemon:
        """An HLC (a restarted one: a new session id, so a new HELLO) on the line's HLC end."""
        return HlcDaemon(self.cfg, LineEnd("hlc", self.down, self.up, self.vt), OpenLoopAll(),
                         session_id=session_id, time_ns=self.vt)

    def _frame(self, rec: FrameRecord) -> None:
        for k, mask in enumerate(rec.valve_mask):
            self.logged[rec.first_tick + k] = mask
        if self.log is not None:
            self.log.recorder.frame(rec)

    def run(self, periods: int, before_hlc: Callable[[int], None] = lambda p: None,
            silent: bool = False) -> None:
        """`periods` periods on the timeline; `silent`: the HLC does not step (its link goes quiet)."""
        self.before_hlc, self.hlc_silent = before_hlc, silent
        for _ in range(periods):
            self.timeline.run_period(self.period)
            if self.log is not None:
                self.log.drain(self.vt.now_ns)
            self.period += 1
        self.hlc_silent = False

    def masks_from(self, tick: int) -> tuple[list[int], list[int]]:
        """(written, logged) masks of every tick from `tick` on."""
        return ([m for t, m in sorted(self.hal.masks.items()) if t >= tick],
                [m for t, m in sorted(self.logged.items()) if t >= tick])

    def finish(self) -> None:
        self.hal.close()
        if self.log is not None:
            self.log.finish(self.loop.next_tick * 125_000, "estop test ended")


def test_estop_engage_stops_every_valve_within_two_ticks_and_is_logged_and_reported(tmp_path: Path) -> None:
    pair = Pair(log_dir=tmp_path / "run")
    pair.run(40)
    assert all(m == cat.MODE_OPEN_LOOP for m in pair.llc.node.modes)
    written, logged = pair.masks_from(30 * pair.n)
    assert any(written) and written == logged  # energized, and the log shows what was written

    def press(p: int) -> None:  # a person's `kill -USR1` at period 40
        if p == 40:
            signal.raise_signal(signal.SIGUSR1)  # the handler has run when this returns

    with pair.hlc.estop_on_signals():
        pair.run(40, press)
    assert pair.taken_at is not None
    written, logged = pair.masks_from(pair.taken_at + 2)
    assert len(written) > 30 * pair.n and not any(written) and not any(logged)
    assert not any(pair.masks_from(pair.taken_at)[0])  # in lockstep (between ticks): from the very next one
    assert pair.llc.node.estopped and pair.scheduler.estop_requested
    assert pair.scheduler.estop_tick == pair.taken_at
    assert all(m == cat.MODE_DISABLED for m in pair.llc.node.modes) and pair.law.safe
    [(engage, txn)] = pair.hlc.node.estops
    assert engage and txn.status == "ok"
    assert pair.llc.node._status_message(pair.period).faults & cat.FAULT_ESTOP  # in LLC_STATUS while engaged
    # release: re-armed, but every joint disabled until an ENABLE
    pair.hlc.estop(False)
    pair.run(20)
    assert not pair.llc.node.estopped and pair.scheduler.estop_tick is None
    assert all(m == cat.MODE_DISABLED for m in pair.llc.node.modes)
    assert not any(pair.masks_from(pair.taken_at)[0])
    assert not pair.llc.node._status_message(pair.period).faults & cat.FAULT_ESTOP
    pair.finish()
    events = [json.loads(m.data) for m in iter_run(tmp_path / "run", topics=["/llc/events"])]
    said = [(e["level"], e["message"]) for e in events if "e-stop" in e["message"]]
    assert [level for level, _ in said] == [4, 3]  # error, then warning (foxglove.Log levels)
    assert said[0][1].startswith("e-stop engaged by HLC") and said[1][1].startswith("e-stop released by HLC")
    status = [json.loads(m.data) for m in iter_run(tmp_path / "run", topics=["/llc/status"])]
    assert {s["estop"] for s in status} == {True, False}


def test_while_engaged_enable_is_refused_and_nothing_energizes_then_release_and_enable_work() -> None:
    pair = Pair()
    pair.run(20)
    pair.hlc.estop(True)
    pair.run(10)
    assert pair.taken_at is not None
    session = pair.hlc.session
    enable = session.submit(cat.Enable(txn=0, joint_mask=cat.JOINT_MASK_ALL, mode=cat.MODE_OPEN_LOOP))
    gains = session.submit(cat.Gains(txn=0, joint=cat.JOINT_ALL, stiffness=30.0, damping=0.0,
                                     feedforward=0.0))
    position = session.submit(cat.Enable(txn=0, joint_mask=1, mode=cat.MODE_POSITION))
    pair.run(30, lambda p: session.set_state(cat.JointSetpoints(position=(4000,) * cat.JOINTS)))
    assert enable.status == position.status == "refused"
    assert enable.reply == cat.TxnResult(txn=enable.txn, status=cat.STATUS_ESTOPPED)
    assert gains.status == "ok"  # kept, but nothing is in a mode that would use it
    assert not any(pair.masks_from(pair.taken_at + 2)[0])  # DUTY_CYCLES every period, set-points too
    assert all(m == cat.MODE_DISABLED for m in pair.llc.node.modes)
    # release with the scenario's ENABLE again (what SIGUSR2 does): the valves work again
    release = pair.hlc.estop(False, reenable=True)
    pair.run(30)
    assert release.status == "ok" and not pair.llc.node.estopped
    assert all(m == cat.MODE_OPEN_LOOP for m in pair.llc.node.modes)
    assert any(pair.masks_from((pair.period - 10) * pair.n)[0])


def test_a_new_hello_does_not_release_an_engaged_estop() -> None:
    pair = Pair()
    pair.run(20)
    pair.hlc.estop(True)
    pair.run(10)
    assert pair.taken_at is not None and pair.llc.node.estopped
    pair.hlc = pair.new_hlc(0x5EED)  # the HLC restarts: a new session, its ENABLE with it
    pair.run(40)
    assert pair.llc.session.counters.handshakes == 2 and pair.hlc.session.counters.handshakes == 1
    assert pair.llc.node.estopped and pair.scheduler.estop_requested
    assert pair.hlc.session.counters.txn_failed >= 1  # the new session's ENABLE, refused
    assert not any(pair.masks_from(pair.taken_at + 2)[0])
    # only an explicit release clears it (from the new HLC too)
    pair.hlc.estop(False, reenable=True)
    pair.run(30)
    assert not pair.llc.node.estopped and any(pair.masks_from((pair.period - 10) * pair.n)[0])


def test_the_watchdog_still_makes_everything_safe_and_a_handshake_leaves_the_estop_engaged() -> None:
    pair = Pair()
    pair.run(20)
    pair.hlc.estop(True)
    pair.run(10)
    pair.run(pair.cfg.link.watchdog_periods + 5, silent=True)  # the LLC alone: the HLC is silent
    assert pair.llc.session.counters.link_lost == 1 and pair.llc.node.estopped
    pair.run(40)  # the old HLC hears the LLC has no session and opens a new one
    assert pair.llc.session.counters.handshakes >= 2 and pair.llc.node.estopped
    assert not any(pair.masks_from(pair.taken_at or 0)[0])


# ---- the HLC's side --------------------------------------------------------------------------

def test_an_estop_jumps_the_hlcs_queue_and_the_newest_request_wins() -> None:
    session = HlcSession(CFG.link, Identity.from_config(CFG, 1))
    first = session.submit(cat.Enable(txn=0, joint_mask=1, mode=cat.MODE_OPEN_LOOP))
    first.status = "sent"  # in flight: the ack tracking waits for it, so it stays first
    gains = session.submit(cat.Gains(txn=0, joint=0, stiffness=1.0, damping=0.0, feedforward=0.0))
    engage = session.submit(cat.Estop(txn=0, engage=cat.ESTOP_ENGAGE), urgent=True)
    assert session.transactions == [first, engage, gains]
    release = session.submit(cat.Estop(txn=0, engage=cat.ESTOP_RELEASE), urgent=True)
    assert session.transactions == [first, release, gains] and engage.status == "superseded" and engage.done
    session.max_pending = 3
    with pytest.raises(OverflowError):
        session.submit(cat.ParamGet(txn=0, param_id=1))
    again = session.submit(cat.Estop(txn=0, engage=cat.ESTOP_ENGAGE), urgent=True)  # never refused
    assert session.transactions == [first, again, gains]
    assert len({t.txn for t in (first, gains, engage, release, again)}) == 5


def test_sigusr1_and_sigusr2_ask_the_hlc_for_an_estop_engage_and_release() -> None:
    pair = Pair()
    pair.run(10)
    hlc = pair.hlc
    before = signal.getsignal(signal.SIGUSR1), signal.getsignal(signal.SIGUSR2)
    with hlc.estop_on_signals():
        signal.raise_signal(signal.SIGUSR1)  # the handler has run when this returns (main thread)
        pair.run(5)
        assert [e for e, _ in hlc.node.estops] == [True] and pair.llc.node.estopped
        signal.raise_signal(signal.SIGUSR2)
        pair.run(20)
    assert (signal.getsignal(signal.SIGUSR1), signal.getsignal(signal.SIGUSR2)) == before
    assert [e for e, _ in hlc.node.estops] == [True, False] and not pair.llc.node.estopped
    assert all(m == cat.MODE_OPEN_LOOP for m in pair.llc.node.modes)  # SIGUSR2 sends the ENABLE again
    assert hlc.summary()["estops"] == [{"engage": True, "status": "ok"}, {"engage": False, "status": "ok"}]


# ---- the scheduler's hand-off ----------------------------------------------------------------

def test_estop_and_release_take_effect_at_the_next_step() -> None:
    sched = TickScheduler.from_config(CFG, ConstantDuty.uniform(JOINTS, 100, 100))
    masks = [sched.step(t) for t in range(300)]
    assert masks[-1] != 0
    sched.estop()
    assert sched.output == 0 and sched.estop_requested and sched.estop_tick is None
    assert all(sched.step(t) == 0 for t in range(300, 500))
    assert sched.estop_tick == 300
    sched.release()
    assert not sched.estop_requested
    masks = [sched.step(t) for t in range(500, 800)]
    assert all(masks) and sched.estop_tick is None  # energized again at once: the law kept running


def test_a_concurrent_estop_never_leaves_an_energized_write_after_it_is_acknowledged() -> None:
    """The tick thread steps as the runner does (write the output, then step) while this
    thread calls estop() at a random moment, with a 1 µs switch interval so the threads
    interleave inside step(). Every write after the acknowledged tick is 0, and every write
    from two ticks after the one in progress when estop() returned."""
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    rng = random.Random(6)
    try:
        for _ in range(25):
            sched = TickScheduler.from_config(CFG, ConstantDuty.uniform(JOINTS, 100, 100))
            written: list[int] = []
            started = threading.Event()
            until = [1 << 62]

            def ticks(sched: TickScheduler = sched, written: list[int] = written,
                      started: threading.Event = started, until: list[int] = until) -> None:
                t = 0
                while t < until[0]:
                    written.append(sched.output)  # hal.write_outputs(t, sched.output)
                    sched.step(t)
                    t += 1
                    if t == 250:
                        started.set()

            thread = threading.Thread(target=ticks)
            thread.start()
            assert started.wait(60.0)
            time.sleep(rng.uniform(0.0, 0.002))
            sched.estop()
            k0 = sched.counters.ticks  # steps done when estop() returned (or later)
            deadline = time.monotonic() + 60.0
            while sched.estop_tick is None and time.monotonic() < deadline:
                time.sleep(0)
            ack = sched.estop_tick
            assert ack is not None and ack <= k0 + 1
            until[0] = ack + 400
            thread.join(60.0)
            assert not thread.is_alive()
            assert any(written[200:ack])  # it was energized before
            assert not any(written[ack + 1:]), "an energized write after the acknowledged stop"
            assert not any(written[k0 + 2:])
    finally:
        sys.setswitchinterval(switch)


def test_the_watchdog_de_energizes_every_valve_at_the_next_tick_and_a_new_session_drives_again() -> None:
    """The watchdog's safe state, like ESTOP, at the next tick — not at each joint's
    next period start (with DUTY % pulses in flight that would be up to a PWM period later)."""
    pair = Pair()
    pair.run(20)
    written, _ = pair.masks_from(10 * pair.n)
    assert any(written)
    pair.run(pair.cfg.link.watchdog_periods + 5, silent=True)  # the HLC falls silent
    lost_at = pair.llc.lost_at  # the boundary that took the watchdog's decision
    assert lost_at is not None and pair.llc.session.counters.link_lost == 1
    assert not any(pair.masks_from(lost_at)[0])  # from the very next tick on, nothing energized
    assert not any(pair.masks_from(lost_at)[1])
    pair.run(60)  # the HLC opens a new session, ENABLEs and commands again
    assert pair.llc.session.counters.handshakes >= 2 and not pair.llc.node.estopped
    written, _ = pair.masks_from((pair.period - 10) * pair.n)
    assert any(written)  # re-armed: the new session's commands drive the valves
