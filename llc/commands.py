"""The LLC's transactions: ENABLE, GAINS, PARAM_SET / PARAM_GET and ESTOP, each answered.

`CommandHandler` is the session's transaction handler (`protocol.session.LlcSession`): it
takes a transaction and returns its reply, keeping what the transactions set — every joint's
mode, its gains, the set-point a position joint holds until JOINT_SETPOINTS, and the e-stop
latch. No I/O: what it changes is told to `events(level, text)` (the node's log). What the
tick reads it changes through `hand_over` (the node's: staged for the tick to adopt with the
rest of the hand-off, `llc.commits`): the law's, and the scheduler's stop and re-arm
(`stop_valves`, `release_valves`, with the handler's own view of them, `valves_stopped`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from config.schema import Robot3Config
from llc.commits import Install
from llc.control.commanded import POSITION_MODES, CommandedLaw
from llc.laws import OpenLoopDuty
from llc.params import LlcParams
from llc.scheduler import TickScheduler
from protocol import catalog as cat

Events = Callable[[str, str], None]  # (level, text) for the log
MODE_NAMES = {cat.MODE_DISABLED: "disabled", cat.MODE_OPEN_LOOP: "open-loop", cat.MODE_POSITION: "position",
              cat.MODE_POSITION_FF: "position+ff"}


def _quiet(level: str, text: str) -> None:
    """No log."""


def _at_once(install: Install, *args: object) -> None:
    install(*args)


class CommandHandler:
    def __init__(self, cfg: Robot3Config, law: OpenLoopDuty | CommandedLaw, scheduler: TickScheduler,
                 events: Events = _quiet, hand_over: Callable[..., None] = _at_once,
                 counts: Callable[[], Sequence[int]] | None = None) -> None:
        self.cfg = cfg
        self.law = law
        self.scheduler = scheduler
        self.events = events
        self.hand_over = hand_over
        # the pot counts a transaction reads (the node's: the sensor frame it computes from)
        self.counts = counts if counts is not None else (lambda: scheduler.raw)
        self.valves_stopped = False  # a stop handed to the scheduler and not released since
        joints = len(cfg.robot.joints)
        self.modes = [cat.MODE_DISABLED] * joints
        self.gains: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * joints
        self.hold = [0.0] * joints  # a position joint's set-point until JOINT_SETPOINTS
        self.positional = isinstance(law, CommandedLaw)  # the position modes are available
        self.estopped = False  # ESTOP engaged by the HLC: latched until an ESTOP release, across sessions
        self.params = (LlcParams(law, [j.name for j in cfg.robot.joints], self._param_changed)
                       if isinstance(law, CommandedLaw) else None)

    def reset(self) -> None:
        """A new session: a new HLC enables what it wants and sets its own gains (called before
        the frames after its HELLO, so an ENABLE in the same batch applies)."""
        n = len(self.modes)
        self.modes = [cat.MODE_DISABLED] * n
        self.gains = [(0.0, 0.0, 0.0)] * n

    def disable_all(self) -> None:
        self.modes = [cat.MODE_DISABLED] * len(self.modes)

    def stop_valves(self) -> None:
        """Every valve off from the tick that adopts this (`TickScheduler.estop`)."""
        self.hand_over(self.scheduler.estop)
        self.valves_stopped = True

    def release_valves(self) -> None:
        self.hand_over(self.scheduler.release)
        self.valves_stopped = False

    @property
    def open_loop(self) -> list[bool]:
        """Which joints are in open-loop duty mode (what `OpenLoopDuty.publish` takes)."""
        return [mode == cat.MODE_OPEN_LOOP for mode in self.modes]

    def angle_now(self, joint: int) -> float:
        """Joint `joint`'s angle from its pot's latest count (`counts`), clipped into its range:
        the pots read beyond the stops (`robot.adc.pot_margin_rad`), and a set-point must not
        (the law refuses one, which would take the daemon down)."""
        jc = self.cfg.robot.joints[joint]
        adc = self.cfg.robot.adc
        q = jc.angle_of_counts(self.counts()[jc.pot_channel], adc.bits, adc.pot_margin_rad)
        return min(max(q, jc.min_rad), jc.max_rad)

    def __call__(self, message: object) -> cat.TxnResult | cat.ParamValue:
        """ENABLE takes every mode when the law is the `CommandedLaw` (disabled and open-loop
        only with the bare open-loop law); GAINS sets a joint's (or all joints') stiffness,
        damping and feed-forward; PARAM_SET / PARAM_GET the run-time parameters (`llc.params`).
        ESTOP (`_estop`) overrides all of it: while it is engaged ENABLE of any mode but
        disabled is refused (STATUS_ESTOPPED), and GAINS, parameters and the latest-value
        commands are kept but reach no valve (the node keeps the law safe)."""
        if isinstance(message, cat.Estop):
            return self._estop(message)
        if isinstance(message, cat.Enable):
            return self._enable(message)
        if isinstance(message, cat.Gains):
            return self._gains(message)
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

    def _enable(self, message: cat.Enable) -> cat.TxnResult:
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
                if new != old:
                    name = self.cfg.robot.joints[joint].name
                    self.events("info", f"parameter {name}.mode: {MODE_NAMES[old]} -> {MODE_NAMES[new]}")
                rearm = new in POSITION_MODES and old in POSITION_MODES and self._faulted(joint)
                if rearm:  # ENABLE of a joint the spring law disabled for its sensor re-arms it
                    name = self.cfg.robot.joints[joint].name
                    self.events("warning", f"joint {name} re-armed by ENABLE after a sensor fault")
                if new in POSITION_MODES and (old not in POSITION_MODES or rearm):
                    assert isinstance(self.law, CommandedLaw)
                    self.hold[joint] = self.angle_now(joint)
                    self.law.enter_position(joint)
                self.modes[joint] = new
        return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)

    def _faulted(self, joint: int) -> bool:
        """The spring law has latched a sensor fault on `joint` (`SpringLaw.faults`)."""
        return isinstance(self.law, CommandedLaw) and bool(self.law.spring.faults[joint])

    def _gains(self, message: cat.Gains) -> cat.TxnResult:
        if not isinstance(self.law, CommandedLaw):
            return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNSUPPORTED)
        spring = self.law.spring
        if not (0.0 <= message.stiffness <= spring.max_stiffness and 0.0 <= message.damping
                <= spring.max_damping and abs(message.feedforward) <= spring.max_torque):
            return cat.TxnResult(txn=message.txn, status=cat.STATUS_OUT_OF_RANGE)
        if message.joint != cat.JOINT_ALL and not 0 <= message.joint < len(self.gains):
            return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNKNOWN_JOINT)
        targets = range(len(self.gains)) if message.joint == cat.JOINT_ALL else [message.joint]
        for joint in targets:
            before = self.gains[joint]
            self.gains[joint] = (message.stiffness, message.damping, message.feedforward)
            if before != self.gains[joint]:
                name = self.cfg.robot.joints[joint].name
                self.events("info", f"parameter {name}.gains: {before} -> {self.gains[joint]}")
        return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)

    def _estop(self, message: cat.Estop) -> cat.TxnResult:
        """ESTOP engage: the scheduler stops every valve (from the tick that adopts the hand-off,
        with everything else it changed: `TickScheduler.estop`), every joint goes to disabled,
        and it latches: a new session does not clear it, only ESTOP release does. Release
        re-arms the scheduler and leaves every joint disabled: the HLC must ENABLE again. Both
        are idempotent (answered ok again)."""
        engage = message.engage == cat.ESTOP_ENGAGE
        if engage:
            self.stop_valves()  # first: the valves, before any bookkeeping
            self.disable_all()
            self.law.publish_safe()
        elif self.estopped:
            self.release_valves()
        if engage != self.estopped:
            what = ("e-stop engaged by HLC: every valve de-energized, every joint disabled" if engage
                    else "e-stop released by HLC: every joint disabled until ENABLE")
            self.events("error" if engage else "warning", what)
        self.estopped = engage
        return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)

    def _param_changed(self, name: str, old: float, new: float) -> None:
        self.events("info", f"parameter {name}: {old:g} -> {new:g}")
