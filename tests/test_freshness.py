"""The sensor reference and a command's age (protocol/freshness.py), and the LLC session's
refusal of stale sensor-dependent commands."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from config.schema import LinkConfig
from protocol import catalog as cat
from protocol.codec import Frame
from protocol.freshness import TOO_OLD, command_age, join, sensor_ref, split
from protocol.session import LinkState, Outgoing
from tests.test_protocol_session import Link

N = 100  # ticks per period
WRAP_PERIOD = (1 << 32) // N  # the period whose first tick no longer fits the 32-bit wire tick


@given(st.integers(0, 15), st.integers(0, 15))
def test_the_reference_travels_as_two_nibbles(high: int, low: int) -> None:
    assert split(join(high, low)) == (high, low)


@given(st.integers(0, 10**9), st.integers(0, 255))
def test_the_age_inverts_the_reference_also_across_the_tick_wrap(frame: int, age: int) -> None:
    # the HLC computes the reference from the 32-bit wire tick; the LLC, from its own period
    ref = sensor_ref(frame * N & 0xFFFFFFFF, N)
    got = command_age(ref, frame + age, N)
    assert got <= age  # the nearest frame with that reference: never older than the true one
    assert sensor_ref((frame + age - got) * N & 0xFFFFFFFF, N) == ref
    if frame > 300 and not WRAP_PERIOD - 300 < frame + age < WRAP_PERIOD + 300:
        assert got == age  # away from the wrap the reference is exact for every age below 256


def test_a_reference_from_the_future_is_too_old() -> None:
    assert command_age(5, 3, N) == TOO_OLD  # period 3 has seen frames 0..3 only


def test_a_stale_command_is_refused_and_counted_and_the_newest_fresh_one_holds() -> None:
    # the HLC stops hearing sensor frames (its computation stalls on the last one) but goes on
    # sending: once its commands are older than the limit the LLC refuses them; the link is
    # alive (no watchdog trip) and the law keeps the newest fresh value
    starved = {"on": False}

    def drop_sensor(index: int, message: object) -> bool:
        return starved["on"] and isinstance(message, cat.SensorFrame)

    cfg = LinkConfig(max_command_age_periods=3, silence_periods=100, watchdog_periods=4)
    link = Link(cfg, up=drop_sensor)
    fresh = cat.JointSetpoints(position=(7,) * cat.JOINTS)
    for _ in range(10):
        link.hlc.set_state(fresh)
        link.run(1)
    assert link.llc.state == LinkState.RUNNING and link.llc.counters.stale_commands == 0
    # the set-point went out with the reference of the newest frame the HLC had: two periods
    # before the one that took it in this harness (set before the HLC's step, sent after it)
    assert link.llc.computed_from[cat.JointSetpoints] == link.period - 3
    starved["on"] = True
    stale = []
    for k in range(8):  # (as long as the credit the last sensor frame gave lasts)
        link.hlc.set_state(cat.JointSetpoints(position=(100 + k,) * cat.JOINTS))
        link.run(1)
        stale.append(link.llc.counters.stale_commands)
    # ages 2 and 3 still taken, then each one refused
    assert stale == [0, 0, 0, 1, 2, 3, 4, 5]
    assert link.llc.state == LinkState.RUNNING and link.llc.counters.link_lost == 0
    held = link.llc.commanded[cat.JointSetpoints]
    assert isinstance(held, cat.JointSetpoints) and held.position[0] == 102  # the last fresh one


def test_the_hlc_stamps_each_state_with_the_frame_taken_in_before_it_was_set() -> None:
    link = Link()
    link.run(3)
    hlc = link.hlc

    def sensor(period: int) -> list[tuple[Frame, object]]:
        frame = cat.SensorFrame(tick=(period * N) & 0xFFFFFFFF, counts=(0,) * cat.CHANNELS)
        seq, credit, ack = link.llc.header()
        return link.up.carry([Outgoing(frame, seq, credit, ack)])

    hlc.take(link.period, sensor(300))  # type: ignore[arg-type]
    assert hlc.sensor_ref == 300 % 256
    hlc.set_state(cat.FootForces(force=(0.0,) * (3 * cat.FEET)))
    hlc.take(link.period, sensor(301))  # type: ignore[arg-type]
    out = hlc.emit(link.period)  # a newer frame came in after the state was set: it keeps its own
    forces = [o for o in out if isinstance(o.message, cat.FootForces)]
    assert [join(o.credit, o.ack) for o in forces] == [300 % 256]
