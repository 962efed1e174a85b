"""The HLC node: the HLC's whole per-period logic, pure — ingest, update, emit.

One `step(period, received)` per PWM period:

1. **ingest** the frames that arrived since the last step: the session takes them in (the
   handshake, credit, acks, and the newest sensor frame), and the LLC's status faults are noted;
2. **update**: e-stop requests first, then the scenario (behaviour, posture control, IK, gait)
   computes this period's commands from the newest sensor frame — the one that completed the
   LLC's latest period, not the one before it;
3. **emit**: the session returns the frames to send; each downlink frame carries the reference
   of the sensor frame its command was computed from (`protocol.freshness`).

No I/O, no clock: the daemon (`hlc.daemon`, a select loop on a port), the lockstep simulator
and the replay are shells that hand it frames and write what it returns.
"""

from __future__ import annotations

from collections.abc import Sequence

from config.schema import Robot3Config
from hlc.scenarios import Scenario
from protocol import catalog as cat
from protocol.codec import Frame
from protocol.session import HlcSession, Identity, LinkState, Outgoing, Transaction


class HlcNode:
    def __init__(self, cfg: Robot3Config, scenario: Scenario, session_id: int) -> None:
        self.cfg = cfg
        self.scenario = scenario
        # each new session: the scenario submits again what the LLC forgot (ENABLE)
        self.session = HlcSession(cfg.link, Identity.from_config(cfg, session_id),
                                  on_session=lambda: scenario.on_session(self.session))
        self.first_command_period: int | None = None
        self.command_periods = 0  # periods in which the scenario's commands were set
        self.estops: list[tuple[bool, Transaction]] = []  # (engage, its txn) of every ESTOP, newest last
        self.llc_faults = 0  # the newest LLC_STATUS's fault bits (catalog FAULT_BITS)
        self.llc_faults_seen = 0  # every bit any LLC_STATUS of the run carried

    def estop(self, engage: bool = True, reenable: bool = False) -> Transaction:
        """ESTOP engage or release through the session's transactions (urgent: before anything
        queued, behind only a txn in flight; acknowledged and retransmitted like ENABLE).
        `reenable` after a release submits the scenario's session transactions again, as a
        new session would."""
        action = cat.ESTOP_ENGAGE if engage else cat.ESTOP_RELEASE
        t = self.session.submit(cat.Estop(txn=0, engage=action), urgent=True)
        self.estops.append((engage, t))
        if not engage and reenable:
            self.scenario.on_session(self.session)
        return t

    def step(self, period: int, received: Sequence[tuple[Frame, cat.Message]]) -> list[Outgoing]:
        session = self.session
        before = session.state
        session.take(period, received)  # ingest
        for _, message in received:
            if isinstance(message, cat.LlcStatus):
                self.llc_faults = message.faults
                self.llc_faults_seen |= message.faults
        # update, on the newest sensor frame; not in the step that opens a session: its first
        # frames (the scenario's ENABLE, or a heartbeat) go out at once, as the LLC's watchdog
        # counts from its HELLO, and the behaviour's first step may be a long one
        if session.state == LinkState.RUNNING and before == LinkState.RUNNING:
            if self.first_command_period is None:
                self.first_command_period = period
            on_faults = getattr(self.scenario, "on_llc_faults", None)
            if on_faults is not None:  # a scenario that recovers from the LLC's faults
                on_faults(period - self.first_command_period, self.llc_faults)
            sensor = session.last_sensor
            for message in self.scenario.commands(period - self.first_command_period, sensor):
                session.set_state(message)
            self.command_periods += 1
        return session.emit(period)  # emit
