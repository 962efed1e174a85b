"""The session layer (protocol/session.py) end to end through the real codec: handshake,
watchdog, latest-value state, transactions, credit, sequence gaps — with frames lost on
purpose. One period of latency each way, as on the 115200 bps line."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from hypothesis import given, settings
from hypothesis import strategies as st

from config.schema import LinkConfig
from protocol import catalog as cat
from protocol.codec import Frame, FrameDecoder
from protocol.session import HlcSession, Identity, LinkState, LlcSession, Outgoing, ReplyMessage, TxnMessage

IDENTITY = Identity(session_id=0, config_hash=0xC0FFEE, channels=42, valves=48, joints=24,
                    tick_hz=8000, pwm_hz=80)
Drop = Callable[[int, object], bool]


def keep(index: int, message: object) -> bool:
    return False


class Wire:
    """One direction of the link: encode, lose what `drop` says, decode."""

    def __init__(self, drop: Drop = keep) -> None:
        self.decoder = FrameDecoder()
        self.drop = drop
        self.sent = 0
        self.carried: list[object] = []

    def carry(self, frames: list[Outgoing]) -> list[tuple[Frame, object]]:
        data = b""
        for o in frames:
            index = self.sent
            self.sent += 1
            if not self.drop(index, o.message):
                data += o.wire()
        got = self.decoder.feed_messages(data)
        self.carried.extend(m for _, m in got)
        return got


class Executor:
    """The LLC's transaction handler: records what ran."""

    def __init__(self) -> None:
        self.ran: list[TxnMessage] = []
        self.params: dict[int, float] = {1: 0.5}

    def __call__(self, message: TxnMessage) -> ReplyMessage:
        self.ran.append(message)
        if isinstance(message, cat.ParamGet):
            known = message.param_id in self.params
            return cat.ParamValue(txn=message.txn, param_id=message.param_id,
                                  value=self.params.get(message.param_id, 0.0),
                                  status=cat.STATUS_OK if known else cat.STATUS_UNKNOWN_PARAM)
        if isinstance(message, cat.ParamSet):
            if message.param_id not in self.params:
                return cat.TxnResult(txn=message.txn, status=cat.STATUS_UNKNOWN_PARAM)
            self.params[message.param_id] = message.value
        return cat.TxnResult(txn=message.txn, status=cat.STATUS_OK)


class Link:
    """An HLC and an LLC session joined by two lossy wires, stepped period by period."""

    def __init__(self, cfg: LinkConfig | None = None, down: Drop = keep, up: Drop = keep,
                 llc_identity: Identity = IDENTITY) -> None:
        self.cfg = cfg or LinkConfig()
        self.executor = Executor()
        self.llc = LlcSession(self.cfg, dataclasses.replace(llc_identity, session_id=7), self.executor)
        self.hlc = HlcSession(self.cfg, dataclasses.replace(IDENTITY, session_id=9))
        self.down = Wire(down)
        self.up = Wire(up)
        self.period = 0
        self.to_hlc: list[tuple[Frame, object]] = []
        self.hlc_silent = False
        self.hlc_sent_per_period: list[int] = []
        self.llc_queued = 0  # frames the LLC pretends are still waiting in its receiver

    def step(self) -> None:
        p = self.period
        out = [] if self.hlc_silent else self.hlc.step(p, self.to_hlc)
        self.hlc_sent_per_period.append(len(out))
        to_llc = self.down.carry(out)
        llc_out = self.llc.step(p, to_llc, self.llc_queued)
        seq, credit, ack = self.llc.header(self.llc_queued)
        sensor = cat.SensorFrame(tick=(p * 100) & 0xFFFFFFFF, counts=(2048,) * cat.CHANNELS)
        self.to_hlc = self.up.carry([*llc_out, Outgoing(sensor, seq, credit, ack)])
        self.period += 1

    def run(self, periods: int) -> None:
        for _ in range(periods):
            self.step()


def test_handshake_opens_a_session_on_both_sides() -> None:
    link = Link()
    link.run(3)
    assert link.llc.state == link.hlc.state == LinkState.RUNNING
    assert link.llc.counters.handshakes == link.hlc.counters.handshakes == 1
    assert not link.llc.safe
    assert link.llc.peer_session == 9 and link.hlc.peer_session == 7


def test_a_hello_with_another_robot_config_is_refused_with_the_reason() -> None:
    other = dataclasses.replace(IDENTITY, config_hash=0xBAD)
    link = Link(llc_identity=other)
    link.run(20)
    assert link.llc.state == LinkState.WAITING and link.hlc.state == LinkState.WAITING
    assert link.llc.counters.hello_refused >= 2  # the HLC keeps asking, every hello_periods
    texts = [m for m in link.up.carried if isinstance(m, cat.Text)]
    assert texts and "config_hash" in texts[0].text


def _driving_link() -> Link:
    """A link whose session is up and whose LLC has been commanded duties."""
    link = Link()
    link.run(5)
    link.hlc.set_state(cat.DutyCycles(duty=(30,) * cat.VALVES))
    link.run(1)
    assert cat.DutyCycles in link.llc.commanded
    return link


def test_watchdog_goes_safe_after_the_configured_periods_and_recovers_by_handshake() -> None:
    link = _driving_link()
    last_heard = link.period - 1
    link.hlc_silent = True
    while link.llc.state == LinkState.RUNNING:
        link.step()
    assert link.period - 1 - last_heard == link.cfg.watchdog_periods
    assert link.llc.safe and link.llc.commanded == {}
    assert link.llc.counters.link_lost == 1
    link.hlc_silent = False
    link.run(link.cfg.hello_periods + 4)
    assert link.llc.state == LinkState.RUNNING
    assert link.llc.counters.handshakes == 2


def test_latest_value_state_newest_wins_and_is_never_queued() -> None:
    link = Link()
    link.run(3)
    for duty in (10, 20, 30):
        link.hlc.set_state(cat.DutyCycles(duty=(duty,) * cat.VALVES))
    link.run(1)
    duties = [m for m in link.down.carried if isinstance(m, cat.DutyCycles)]
    assert [d.duty[0] for d in duties] == [30]
    assert link.llc.commanded[cat.DutyCycles].duty[0] == 30  # type: ignore[attr-defined]


def test_a_lost_state_frame_is_superseded_and_counted_as_a_gap() -> None:
    def lose_first_duty(index: int, message: object) -> bool:
        return isinstance(message, cat.DutyCycles) and message.duty[0] == 11
    link = Link(down=lose_first_duty)
    link.run(3)
    link.hlc.set_state(cat.DutyCycles(duty=(11,) * cat.VALVES))
    link.run(1)
    link.hlc.set_state(cat.DutyCycles(duty=(12,) * cat.VALVES))
    link.run(1)
    assert link.llc.commanded[cat.DutyCycles].duty[0] == 12  # type: ignore[attr-defined]
    assert link.llc.counters.seq_gaps == 1


def test_a_transaction_runs_once_and_is_answered() -> None:
    link = Link()
    link.run(3)
    t = link.hlc.submit(cat.ParamGet(txn=0, param_id=1))
    link.run(3)
    assert t.status == "ok" and isinstance(t.reply, cat.ParamValue) and t.reply.value == 0.5
    assert len(link.executor.ran) == 1


def test_a_refused_transaction_is_reported_refused() -> None:
    link = Link()
    link.run(3)
    t = link.hlc.submit(cat.ParamSet(txn=0, param_id=999, value=1.0))
    link.run(3)
    assert t.status == "refused" and link.hlc.counters.txn_failed == 1


def test_a_lost_request_is_retransmitted_and_executed_once() -> None:
    lost = {"n": 0}

    def lose_first_two_sends(index: int, message: object) -> bool:
        if isinstance(message, cat.ParamSet) and lost["n"] < 2:
            lost["n"] += 1
            return True
        return False
    link = Link(down=lose_first_two_sends)
    link.run(3)
    t = link.hlc.submit(cat.ParamSet(txn=0, param_id=1, value=2.0))
    link.run(3 * link.cfg.retransmit_periods + 3)
    assert t.status == "ok" and t.sends == 3
    assert link.hlc.counters.retransmissions == 2
    assert len(link.executor.ran) == 1 and link.executor.params[1] == 2.0


def test_a_lost_answer_is_recovered_from_the_ack_field_without_rerunning() -> None:
    losing = {"on": False}

    def lose_replies(index: int, message: object) -> bool:
        return losing["on"] and isinstance(message, cat.TxnResult)
    link = Link(up=lose_replies)
    link.run(3)
    first = link.hlc.submit(cat.Enable(txn=0, joint_mask=1, mode=cat.MODE_DISABLED))
    link.run(3)
    assert first.status == "ok" and first.reply is not None
    losing["on"] = True
    t = link.hlc.submit(cat.Enable(txn=0, joint_mask=3, mode=cat.MODE_OPEN_LOOP))  # txn 1
    link.run(3)
    assert t.status == "ok" and t.reply is None  # completed by the ack nibble alone
    assert t.sends == 1 and sum(isinstance(m, cat.Enable) for m in link.executor.ran) == 2


def test_txn_zero_of_a_session_is_never_acked_by_the_initial_ack_field() -> None:
    def lose_replies(index: int, message: object) -> bool:
        return isinstance(message, cat.TxnResult)
    link = Link(up=lose_replies)
    link.run(3)
    t = link.hlc.submit(cat.Enable(txn=0, joint_mask=1, mode=cat.MODE_DISABLED))
    link.run((link.cfg.max_retries + 2) * link.cfg.retransmit_periods)
    # the LLC's ack field read 0 before and after: ambiguous, so only an answer could confirm it
    assert t.status == "failed" and len(link.executor.ran) == 1


def test_a_retransmission_after_a_lost_answer_is_answered_again_not_rerun() -> None:
    window = {"until": -1}

    def lose_the_answer_and_the_acks_after_it(index: int, message: object) -> bool:
        if isinstance(message, cat.TxnResult) and window["until"] < 0:
            window["until"] = index + 4  # the answer and the next frames (3 periods of acks)
        return index <= window["until"]
    link = Link(up=lose_the_answer_and_the_acks_after_it)
    link.run(2)
    t = link.hlc.submit(cat.ParamSet(txn=0, param_id=1, value=3.0))
    link.run(4 * link.cfg.retransmit_periods)
    assert t.status == "ok"
    assert len(link.executor.ran) == 1
    assert link.llc.counters.txn_duplicates >= 1


def test_out_of_retries_fails_without_blocking_state_commands() -> None:
    def lose_all_txns(index: int, message: object) -> bool:
        return isinstance(message, cat.ParamGet)
    link = Link(down=lose_all_txns)
    link.run(3)
    t = link.hlc.submit(cat.ParamGet(txn=0, param_id=1))
    for duty in range(0, 40):
        link.hlc.set_state(cat.DutyCycles(duty=(duty,) * cat.VALVES))
        link.step()
    assert t.status == "failed" and t.sends == link.cfg.max_retries + 1
    assert link.llc.commanded[cat.DutyCycles].duty[0] == 39  # type: ignore[attr-defined]


def test_credit_limits_what_the_hlc_sends_per_advertisement() -> None:
    link = Link(cfg=LinkConfig(credit_window=2))
    link.run(3)
    link.hlc.submit(cat.ParamGet(txn=0, param_id=1))
    link.hlc.set_state(cat.DutyCycles(duty=(5,) * cat.VALVES))
    link.hlc.set_state(cat.FootForces(force=(0.0,) * (3 * cat.FEET)))
    link.run(1)
    assert link.hlc_sent_per_period[-1] == 2
    assert link.hlc.counters.credit_stalls == 1
    link.run(1)  # the third goes out with the next advertisement
    assert any(isinstance(m, cat.FootForces) for m in link.down.carried)


def test_the_hlc_sends_no_more_than_the_newest_advertisement() -> None:
    link = Link()
    link.run(3)
    link.llc_queued = link.cfg.credit_window - 1  # the LLC can take one frame per period
    link.step()
    for period in range(6):
        link.hlc.set_state(cat.DutyCycles(duty=(period,) * cat.VALVES))
        link.hlc.set_state(cat.FootForces(force=(1.0,) * (3 * cat.FEET)))
        link.step()
        assert link.hlc_sent_per_period[-1] == 1
    assert link.hlc.counters.credit_stalls >= 6


@settings(max_examples=40, deadline=None)
@given(st.lists(st.booleans(), min_size=60, max_size=60), st.lists(st.booleans(), min_size=60, max_size=60),
       st.lists(st.integers(0, 3), min_size=60, max_size=60))
def test_under_random_loss_no_txn_runs_twice_and_credit_is_respected(
        lose_down: list[bool], lose_up: list[bool], actions: list[int]) -> None:
    link = Link(cfg=LinkConfig(credit_window=3),
                down=lambda i, m: lose_down[i % 60] and i % 7 != 0,
                up=lambda i, m: lose_up[i % 60] and i % 5 != 0)
    submitted = []
    for action in actions:
        if action == 1:
            submitted.append(link.hlc.submit(cat.ParamSet(txn=0, param_id=1, value=float(len(submitted)))))
        elif action == 2:
            link.hlc.set_state(cat.DutyCycles(duty=(action,) * cat.VALVES))
        link.step()
        assert link.hlc_sent_per_period[-1] <= 3  # the window: never more than advertised
    ran = [m.txn for m in link.executor.ran]
    handshakes = link.llc.counters.handshakes
    if handshakes <= 1:
        assert len(ran) == len(set(ran)), "a transaction ran twice in one session"
    for t in submitted:
        if t.status == "ok":
            assert t.txn in ran


def test_a_replayed_command_frame_is_dropped_as_stale() -> None:
    link = Link()
    link.run(3)
    link.hlc.set_state(cat.DutyCycles(duty=(40,) * cat.VALVES))
    out = link.hlc.step(link.period, [])
    old = out[0].wire()
    link.llc.step(link.period, link.down.decoder.feed_messages(old))
    link.hlc.set_state(cat.DutyCycles(duty=(41,) * cat.VALVES))
    newer = link.hlc.step(link.period + 1, [])[0].wire()
    link.llc.step(link.period + 1, link.down.decoder.feed_messages(newer + old))  # the old one again
    assert link.llc.commanded[cat.DutyCycles].duty[0] == 41  # type: ignore[union-attr]
    assert link.llc.counters.stale == 1


def test_on_session_is_told_once_per_new_session() -> None:
    seen: list[int] = []
    cfg = LinkConfig()
    llc = LlcSession(cfg, dataclasses.replace(IDENTITY, session_id=7), Executor(),
                     on_session=lambda: seen.append(llc.counters.handshakes))
    hlc = HlcSession(cfg, dataclasses.replace(IDENTITY, session_id=9))
    hello = hlc.step(0, [])  # HELLO
    decoder = FrameDecoder()
    batch = decoder.feed_messages(b"".join(o.wire() for o in hello))
    llc.step(0, batch)
    assert seen == [1] and llc.counters.handshakes == 1
    llc.step(1, decoder.feed_messages(b"".join(o.wire() for o in hello)))  # same session again
    assert seen == [1]



def test_a_session_the_shell_drops_is_safe_hellos_are_refused_meanwhile_and_then_taken() -> None:
    link = _driving_link()
    link.llc.drop("LLC overrunning")
    link.llc.refuse_sessions = "LLC overrunning"
    assert link.llc.safe and link.llc.commanded == {}
    link.run(3 * link.cfg.hello_periods)
    texts = [m.text for m in link.up.carried if isinstance(m, cat.Text)]
    assert "LLC overrunning" in texts  # the HLC is told why
    assert link.llc.state != LinkState.RUNNING and link.llc.counters.hello_refused >= 2
    assert link.hlc.state != LinkState.RUNNING  # it heard the no-session heartbeat
    link.llc.refuse_sessions = None
    link.run(link.cfg.hello_periods + 4)
    assert link.llc.state == link.hlc.state == LinkState.RUNNING
    assert link.llc.counters.handshakes == 2
