"""The link's session layer: handshake, supervision, latest-value state, transactions, credit.

Two pure state machines, `LlcSession` and `HlcSession`, each stepped once per PWM period with
the frames that arrived since the last step; each returns the frames to send. No I/O and no
clock inside: time is the period index, so the same code runs in the lockstep simulator (in
virtual time, through the link emulator) and in the daemons (on a serial port).

Handshake. The HLC opens a session: it sends HELLO (protocol version, schema hash, robot-config
hash, counts, rates, a random session id) every `hello_periods` until the LLC answers with its
own HELLO. The LLC answers every acceptable HELLO and never sends one unasked (so the two can
never ping-pong). A HELLO whose version, schema hash, config hash or counts differ is refused:
counted, and answered by the LLC with a TEXT error naming the mismatch. While the LLC has no
session it says so every `hello_periods` with a HEARTBEAT carrying its state; an HLC that
believes it is in a session and hears that (the LLC restarted, or its watchdog fired) opens a
new one at once. Each side resets its sequence tracking, transactions and commanded state
when a session starts.

Supervision, counted in periods. The LLC is RUNNING only inside a session; when no valid
command frame (any frame from the HLC, heartbeats included) has arrived for
`watchdog_periods` it goes to LINK_LOST: it forgets every commanded value (`safe` is True, so
the shell de-energizes every valve) and recovers only by a fresh handshake, never by itself.
The HLC sends at least one frame every period (a HEARTBEAT when it has nothing else), and
declares the link lost after `silence_periods` without a frame from the LLC.

Sequence numbers. Each direction numbers its frames mod 256. A receiver counts a jump forward
of d as d − 1 lost frames (`seq_gaps`) and drops a frame from behind (a replay or a duplicate,
`stale`).

Two kinds of command.
- Latest-value state (FOOT_FORCES, JOINT_SETPOINTS, DUTY_CYCLES): the HLC keeps only the
  newest value of each; the LLC keeps the newest it received. Nothing is ever queued behind
  an older value, and a lost one is simply superseded.
- Transactions (ENABLE, GAINS, PARAM_SET, PARAM_GET, ESTOP): stop-and-wait, one outstanding at a
  time, each with a transaction id (`txn`, mod 256). The LLC executes a txn once, answers with
  TXN_RESULT (or PARAM_VALUE), and echoes the low 4 bits of the last txn it processed in the
  ack field of every frame it sends, so a lost answer is recovered from the next frame. The HLC
  retransmits after `retransmit_periods` without either, and reports the txn failed after
  `max_retries`; a retransmitted txn that the LLC already executed is answered again, not
  executed twice. The control loop never waits on any of this. An urgent transaction (ESTOP)
  goes to the front of the queue, behind only the one already in flight, and replaces any of
  its type not yet sent (the newest request wins).

Credit. The LLC advertises in every frame how many command frames it can still buffer until
its next period boundary (`credit_window` minus those queued); the HLC never sends more
frames than the newest advertisement allows (`credit_stalls` counts the periods in which a
frame had to wait). Until the first advertisement of a session the HLC sends only HELLO.
"""

from __future__ import annotations

import dataclasses
import enum
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import NamedTuple

from config.schema import LinkConfig, Robot3Config
from protocol import catalog as cat
from protocol.codec import Frame, encode
from protocol.freshness import SENSOR_DEPENDENT, command_age, join, sensor_ref, split

StateMessage = cat.FootForces | cat.JointSetpoints | cat.DutyCycles
TxnMessage = cat.Enable | cat.Gains | cat.ParamSet | cat.ParamGet | cat.Estop
ReplyMessage = cat.TxnResult | cat.ParamValue
STATE_TYPES = (cat.FootForces, cat.JointSetpoints, cat.DutyCycles)
TXN_TYPES = (cat.Enable, cat.Gains, cat.ParamSet, cat.ParamGet, cat.Estop)
REPLY_TYPES = (cat.TxnResult, cat.ParamValue)
Received = Iterable[tuple[Frame, cat.Message]]
ROLE_LLC, ROLE_HLC = cat.ROLE_LLC, cat.ROLE_HLC


# The session ids of a lockstep simulation (and of a replay of one): fixed, so a run is
# reproducible to the byte; the daemons draw theirs at random.
LOCKSTEP_LLC_SESSION_ID, LOCKSTEP_HLC_SESSION_ID = 0x11C0FFEE, 0x41C0FFEE


class LinkState(enum.IntEnum):
    """A side's link state; the values are the catalog's STATE codes (HEARTBEAT, LLC_STATUS)."""

    WAITING = cat.STATE_WAITING  # no session yet
    RUNNING = cat.STATE_RUNNING  # in a session
    LINK_LOST = cat.STATE_LINK_LOST  # the session ended by silence; a fresh handshake starts the next


@dataclass
class LinkCounters:
    """What each side counts about the link (the codec's decoder counts the bytes)."""

    frames_in: int = 0  # good frames handed to the session
    frames_out: int = 0
    seq_gaps: int = 0  # frames the peer numbered that never arrived
    stale: int = 0  # frames from behind the sequence (replays, duplicates): dropped
    unexpected: int = 0  # frames of a type this side does not take, or outside a session
    hello_refused: int = 0
    handshakes: int = 0
    link_lost: int = 0  # watchdog (LLC) or silence (HLC) trips
    credit_stalls: int = 0  # periods in which a frame waited for credit (HLC)
    retransmissions: int = 0  # (HLC)
    txn_ok: int = 0
    txn_failed: int = 0  # refused by the LLC or out of retries (HLC)
    txn_duplicates: int = 0  # retransmitted txns answered again, not re-executed (LLC)
    stale_commands: int = 0  # foot forces / set-points from a too old sensor frame: refused (LLC)


@dataclass(frozen=True)
class Identity:
    """What a side says about itself in HELLO; both sides must agree on all but the id."""

    session_id: int
    config_hash: int
    channels: int
    valves: int
    joints: int
    tick_hz: int
    pwm_hz: int

    @classmethod
    def from_config(cls, cfg: Robot3Config, session_id: int) -> Identity:
        """Both sides build their identity from their own config; they agree only if the
        configs agree on the robot (joint table, slots) and the rates (`config_hash`)."""
        robot_and_rates = repr((cfg.robot, cfg.llc.tick_hz, cfg.llc.pwm_hz, cfg.llc.slots))
        return cls(
            session_id=session_id, config_hash=zlib.crc32(robot_and_rates.encode()),
            channels=cfg.robot.adc.channels, valves=cfg.robot.valves, joints=len(cfg.robot.joints),
            tick_hz=cfg.llc.tick_hz, pwm_hz=cfg.llc.pwm_hz,
        )

    def hello(self, role: int, credit_window: int) -> cat.Hello:
        return cat.Hello(
            protocol_version=cat.PROTOCOL_VERSION, schema_hash=cat.SCHEMA_HASH,
            config_hash=self.config_hash, role=role, session_id=self.session_id,
            channels=self.channels, valves=self.valves, joints=self.joints,
            tick_hz=self.tick_hz, pwm_hz=self.pwm_hz, max_payload=cat.MAX_PAYLOAD,
            credit_window=credit_window,
        )

    def mismatch(self, hello: cat.Hello, role: int) -> str | None:
        """Why the peer's HELLO is refused, or None."""
        checks = (
            ("role", role, hello.role),
            ("protocol_version", cat.PROTOCOL_VERSION, hello.protocol_version),
            ("schema_hash", cat.SCHEMA_HASH, hello.schema_hash),
            ("config_hash", self.config_hash, hello.config_hash),
            ("channels", self.channels, hello.channels), ("valves", self.valves, hello.valves),
            ("joints", self.joints, hello.joints), ("tick_hz", self.tick_hz, hello.tick_hz),
            ("pwm_hz", self.pwm_hz, hello.pwm_hz),
        )
        for name, ours, theirs in checks:
            if ours != theirs:
                return f"HELLO refused: {name} is {theirs:#x}, expected {ours:#x}"
        return None


class Outgoing(NamedTuple):
    """One frame to send: the message and the header the session gave it."""

    message: cat.Message
    seq: int
    credit: int
    ack: int

    def wire(self) -> bytes:
        return encode(self.message, self.seq, self.credit, self.ack)


class _Sequence:
    """Receive-side sequence tracking of one direction."""

    __slots__ = ("expected",)

    def __init__(self) -> None:
        self.expected: int | None = None

    def accept(self, seq: int, counters: LinkCounters) -> bool:
        """True if the frame is new; counts the frames skipped before it."""
        if self.expected is not None:
            ahead = (seq - self.expected) & 0xFF
            if ahead >= 128:  # behind: a duplicate or a replay
                counters.stale += 1
                return False
            counters.seq_gaps += ahead
        self.expected = (seq + 1) & 0xFF
        return True


class _Side:
    """What both sessions share: identity, state, sequence numbers, counters."""

    role = -1
    peer_role = -1

    def __init__(self, cfg: LinkConfig, identity: Identity,
                 on_session: Callable[[], None] | None = None) -> None:
        self.cfg = cfg
        self.on_session = on_session  # told of every new session, before the frames after its HELLO
        self.identity = identity
        self.counters = LinkCounters()
        self.state = LinkState.WAITING
        self.peer_session: int | None = None
        self._rx = _Sequence()
        self._tx_seq = 0
        self._out: list[Outgoing] = []

    def _send(self, message: cat.Message, credit: int = 0, ack: int = 0) -> None:
        self._out.append(Outgoing(message, self._tx_seq, credit, ack))
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        self.counters.frames_out += 1

    def _take(self) -> list[Outgoing]:
        out, self._out = self._out, []
        return out

    def _hello(self) -> cat.Hello:
        return self.identity.hello(self.role, self.cfg.credit_window)

    def _check_hello(self, hello: cat.Hello) -> bool:
        """Accept or refuse the peer's HELLO; a new session id resets the session."""
        reason = self.identity.mismatch(hello, self.peer_role)
        if reason is not None:
            self.counters.hello_refused += 1
            self._refused(reason)
            return False
        if hello.session_id != self.peer_session or self.state != LinkState.RUNNING:
            self.peer_session = hello.session_id
            self._rx = _Sequence()
            self.state = LinkState.RUNNING
            self.counters.handshakes += 1
            self._new_session()
            if self.on_session is not None:
                self.on_session()
        return True

    def _refused(self, reason: str) -> None: ...

    def _new_session(self) -> None: ...


TransactionHandler = Callable[[TxnMessage], ReplyMessage]  # runs a txn, returns its answer


class LlcSession(_Side):
    """The LLC's side. The shell calls `step` at each of its period boundaries (outside the
    tick path's hot part) with the frames its receiver decoded, and `commanded` tells the
    control laws what to apply; `safe` means de-energize every valve."""

    role, peer_role = ROLE_LLC, ROLE_HLC

    def __init__(self, cfg: LinkConfig, identity: Identity, handler: TransactionHandler,
                 on_session: Callable[[], None] | None = None) -> None:
        super().__init__(cfg, identity, on_session)
        self._handler = handler
        self.commanded: dict[type, StateMessage] = {}  # newest value of each state message type
        # the LLC period of the sensor frame each sensor-dependent command was computed from
        self.computed_from: dict[type, int] = {}
        self._n = identity.tick_hz // identity.pwm_hz  # ticks per period: the reference's unit
        self._last_txn: int | None = None
        self._last_reply: ReplyMessage | None = None
        self._last_valid = 0
        self._heard = 0  # the boundary the frames being taken count for (`take`)
        self._last_hello = -(10**9)
        # while set, every HELLO is refused with this reason (the shell's guard: the LLC cannot
        # keep its ticks, so no session may drive valves); None: sessions as usual
        self.refuse_sessions: str | None = None

    @property
    def safe(self) -> bool:
        return self.state != LinkState.RUNNING

    def drop(self, reason: str) -> None:
        """End the session now, as the watchdog does (`safe` from here on; the HLC hears the
        LLC's no-session heartbeat and opens a new one), saying why to the HLC."""
        if self.state == LinkState.RUNNING:
            self.state = LinkState.LINK_LOST
            self.commanded.clear()
            self._send(cat.Text(severity=cat.SEVERITY_FAULT, text=reason))

    @property
    def ack(self) -> int:
        return 0 if self._last_txn is None else self._last_txn & 0xF

    def credit(self, queued: int = 0) -> int:
        return max(0, self.cfg.credit_window - queued)

    def step(self, period: int, received: Received, queued: int = 0) -> list[Outgoing]:
        """Take the frames that arrived, supervise, and return what to send now besides the
        sensor frame (whose header comes from `header`). `queued`: frames already waiting
        in the receiver for the next step (they use up credit)."""
        self.take(period, received)
        self.supervise(period)
        return self.emit(queued)

    def take(self, period: int, received: Received, between: bool = False) -> None:
        """Take frames in during `period`: the handshake, latest-value state, transactions (run
        by the handler; their answers wait for `emit`). `between`: taken as they arrived after
        the period's boundary, not at it; the watchdog counts them for the next boundary, as if
        that boundary had taken them, so its window is the same either way."""
        self._heard = period + 1 if between else period
        for frame, message in received:
            self._receive(period, frame, message)

    def emit(self, queued: int = 0) -> list[Outgoing]:
        """What the session has to send now, each frame with the current credit and ack."""
        credit, ack = self.credit(queued), self.ack
        return [o._replace(credit=credit, ack=ack) for o in self._take()]

    def supervise(self, period: int) -> None:
        """The period boundary's checks: the watchdog, and without a session the heartbeat
        that says so."""
        if self.state == LinkState.RUNNING and period - self._last_valid >= self.cfg.watchdog_periods:
            self.state = LinkState.LINK_LOST
            self.commanded.clear()
            self.counters.link_lost += 1
            self._send(cat.Text(severity=cat.SEVERITY_FAULT,
                                text=f"link lost: no command for {self.cfg.watchdog_periods} periods"))
        if self.state != LinkState.RUNNING and period - self._last_hello >= self.cfg.hello_periods:
            self._last_hello = period  # no session: say so (the HLC opens one)
            self._send(cat.Heartbeat(period=period & 0xFFFFFFFF, state=int(self.state)))

    def header(self, queued: int = 0) -> tuple[int, int, int]:
        """(seq, credit, ack) for a frame the shell sends itself (the sensor frame)."""
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFF
        self.counters.frames_out += 1
        return seq, self.credit(queued), self.ack

    def _receive(self, period: int, frame: Frame, message: cat.Message) -> None:
        self.counters.frames_in += 1
        if isinstance(message, cat.Hello):
            if self.refuse_sessions is not None:
                self.counters.hello_refused += 1
                self._refused(self.refuse_sessions)
                return
            if self._check_hello(message):
                self._last_valid = self._heard
                self._last_hello = period
                self._send(self._hello())
            return
        if self.state != LinkState.RUNNING or getattr(message, "DIRECTION", "") == "up":
            self.counters.unexpected += 1
            return
        if not self._rx.accept(frame.seq, self.counters):
            return
        self._last_valid = self._heard  # a frame of the session: the link is alive
        if isinstance(message, SENSOR_DEPENDENT):
            # computed from which sensor frame: too old, and it drives nothing (the law keeps
            # the newest fresh value; a slow HLC is not a lost link, so the watchdog is fed)
            age = command_age(join(frame.credit, frame.ack), period, self._n)
            if age > self.cfg.max_command_age_periods:
                self.counters.stale_commands += 1
                return
            self.computed_from[type(message)] = period - age
        if isinstance(message, STATE_TYPES):
            self.commanded[type(message)] = message
        elif isinstance(message, TXN_TYPES):
            self._transaction(message)
        elif not isinstance(message, (cat.Heartbeat, cat.Text)):
            self.counters.unexpected += 1

    def _transaction(self, message: TxnMessage) -> None:
        txn = message.txn
        if txn == self._last_txn and self._last_reply is not None:
            self.counters.txn_duplicates += 1  # our answer was lost: answer again
            self._send(self._last_reply)
            return
        reply = self._handler(message)
        self._last_txn, self._last_reply = txn, reply
        self._send(reply)

    def _new_session(self) -> None:
        self.commanded.clear()
        self.computed_from.clear()
        self._last_txn = None
        self._last_reply = None

    def _refused(self, reason: str) -> None:
        self._send(cat.Text(severity=cat.SEVERITY_ERROR, text=reason))


@dataclass
class Transaction:
    """One HLC transaction and what became of it."""

    message: TxnMessage
    txn: int
    status: str = "queued"  # queued, sent, ok, refused, failed, superseded (by a newer urgent one)
    reply: ReplyMessage | None = None
    sends: int = 0
    last_sent: int = 0
    ack_before: int | None = None  # the LLC's ack field when this txn was first sent

    @property
    def done(self) -> bool:
        return self.status in ("ok", "refused", "failed", "superseded")


class HlcSession(_Side):
    """The HLC's side: `set_state` for latest-value commands, `submit` for transactions,
    `step` once per period with the frames that came in; returns the frames to send."""

    role, peer_role = ROLE_HLC, ROLE_LLC

    def __init__(self, cfg: LinkConfig, identity: Identity, max_pending: int = 64,
                 on_session: Callable[[], None] | None = None) -> None:
        super().__init__(cfg, identity, on_session)
        self.pending_state: dict[type, StateMessage] = {}
        self._pending_ref: dict[type, int] = {}  # the sensor reference each was set with
        self.transactions: list[Transaction] = []  # queued, oldest first; [0] may be in flight
        self.max_pending = max_pending
        self.last_sensor: cat.SensorFrame | None = None
        # the newest sensor frame taken in, as the reference every downlink frame carries
        self.sensor_ref = 0
        self._n = identity.tick_hz // identity.pwm_hz
        self._credit = 0
        self._ack: int | None = None  # the LLC's newest ack field
        self._next_txn = 0
        self._last_heard = 0
        self._last_hello = -(10**9)

    def set_state(self, message: StateMessage) -> None:
        """Newest wins: replaces any value of the same type not yet sent. The value goes out
        with the reference of the newest sensor frame taken in by now (`step`): the frame it
        was computed from, when the caller steps the session before computing."""
        if not isinstance(message, STATE_TYPES):
            raise TypeError(f"{type(message).__name__} is not a latest-value state message")
        self.pending_state[type(message)] = message
        self._pending_ref[type(message)] = self.sensor_ref

    def _send_ref(self, message: cat.Message, ref: int) -> None:
        """A downlink frame: its header's third byte is the sensor reference."""
        self._send(message, *split(ref))

    def submit(self, message: TxnMessage, urgent: bool = False) -> Transaction:
        """Queue a transaction (its `txn` field is assigned here). Refused when the queue is
        full, so a stuck link cannot grow memory without bound; an `urgent` one (ESTOP) is
        never refused and jumps the queue: it goes next, behind only a txn already sent (whose
        answer the ack tracking is waiting for), and replaces any not yet sent of its type
        (the newest wins: an engage after a queued release is not undone by that release)."""
        if not isinstance(message, TXN_TYPES):
            raise TypeError(f"{type(message).__name__} is not a transaction message")
        if len(self.transactions) >= self.max_pending and not urgent:
            raise OverflowError(f"{self.max_pending} transactions already pending")
        txn = self._next_txn
        self._next_txn = (txn + 1) & 0xFF
        t = Transaction(dataclasses.replace(message, txn=txn), txn)
        if urgent:
            kind = type(message)
            for old in [o for o in self.transactions if o.status == "queued" and type(o.message) is kind]:
                old.status = "superseded"
                self.transactions.remove(old)
            ahead = 1 if self.transactions and self.transactions[0].status == "sent" else 0
            self.transactions.insert(ahead, t)
        else:
            self.transactions.append(t)
        return t

    def step(self, period: int, received: Received) -> list[Outgoing]:
        """`take` the frames, then `emit`: for a caller that sets no state in between."""
        self.take(period, received)
        return self.emit(period)

    def take(self, period: int, received: Received) -> None:
        """Ingest the frames that arrived (the newest sensor frame, credit, acks, handshake)
        and supervise the silence; the state set after this goes out with the newest sensor
        frame's reference."""
        for frame, message in received:
            self._receive(period, frame, message)
        if self.state == LinkState.RUNNING and period - self._last_heard >= self.cfg.silence_periods:
            self.state = LinkState.LINK_LOST
            self.counters.link_lost += 1
            self._credit = 0

    def emit(self, period: int) -> list[Outgoing]:
        """The frames to send this period: HELLO without a session, else the head transaction,
        the pending state as far as credit allows, or a heartbeat."""
        if self.state != LinkState.RUNNING:
            if period - self._last_hello >= self.cfg.hello_periods:
                self._last_hello = period
                self._send_ref(self._hello(), self.sensor_ref)
            return self._take()
        self._send_commands(period)
        return self._take()

    def _send_commands(self, period: int) -> None:
        wanted = 0
        head = self.transactions[0] if self.transactions else None
        if head is not None:
            if head.status == "queued" or period - head.last_sent >= self.cfg.retransmit_periods:
                if head.sends > self.cfg.max_retries:
                    head.status = "failed"
                    self.counters.txn_failed += 1
                    self.transactions.pop(0)
                    head = None
                else:
                    wanted += 1
            else:
                head = None
        wanted += len(self.pending_state)
        if wanted == 0:
            wanted = 1  # a heartbeat keeps the LLC's watchdog fed
        if wanted > self._credit:
            self.counters.credit_stalls += 1
        if head is not None and self._credit > 0:
            if head.sends:
                self.counters.retransmissions += 1
            if not head.sends:
                head.ack_before = self._ack  # only a change to this txn's nibble acks it
            head.status = "sent"
            head.sends += 1
            head.last_sent = period
            self._credit -= 1
            self._send_ref(head.message, self.sensor_ref)
        for kind in list(self.pending_state):
            if self._credit <= 0:
                break
            self._credit -= 1
            self._send_ref(self.pending_state.pop(kind), self._pending_ref.pop(kind))
        if not self._out and self._credit > 0:
            self._credit -= 1
            self._send_ref(cat.Heartbeat(period=period & 0xFFFFFFFF, state=int(self.state)), self.sensor_ref)

    def _receive(self, period: int, frame: Frame, message: cat.Message) -> None:
        self.counters.frames_in += 1
        if isinstance(message, cat.Hello):
            if self._check_hello(message):
                self._last_heard = period
                self._credit = frame.credit
                self._ack = frame.ack
            return
        if self.state != LinkState.RUNNING or getattr(message, "DIRECTION", "") == "down":
            self.counters.unexpected += 1
            return
        if not self._rx.accept(frame.seq, self.counters):
            return
        self._last_heard = period
        self._credit = frame.credit  # the newest advertisement replaces the last
        self._ack = frame.ack
        if isinstance(message, cat.SensorFrame):
            self.last_sensor = message
            self.sensor_ref = sensor_ref(message.tick, self._n)
        elif isinstance(message, cat.Heartbeat) and message.state != LinkState.RUNNING:
            self.state = LinkState.WAITING  # the LLC has no session: open a new one now
            self.counters.link_lost += 1
            self._last_hello = -(10**9)
            self._credit = 0
            return
        self._acknowledge(frame.ack, message)

    def _acknowledge(self, ack: int, message: cat.Message) -> None:
        head = self.transactions[0] if self.transactions else None
        if head is None or head.status != "sent":
            return
        if isinstance(message, REPLY_TYPES) and message.txn == head.txn:
            head.reply = message
            ok = message.status == cat.STATUS_OK
            head.status = "ok" if ok else "refused"
        elif ack == head.txn & 0xF and head.ack_before is not None and ack != head.ack_before:
            head.status = "ok"  # the answer itself was lost; the ack field says it ran
        else:
            return
        if head.status == "ok":
            self.counters.txn_ok += 1
        else:
            self.counters.txn_failed += 1
        self.transactions.pop(0)

    def _new_session(self) -> None:
        # The LLC forgot everything: what was in flight is sent again from scratch.
        self._ack = None
        for t in self.transactions:
            t.status, t.sends, t.ack_before = "queued", 0, None
