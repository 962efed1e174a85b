"""The tick's and the link side's inlined fast paths against the general code they skip, for
every input: the scheduler's duty quantiser (`TickScheduler._run_law` inlines `_quantise` for
a float in 0..100), the lateness histogram's on-time case and `SpringLaw.command_for`'s
all-floats-in-range case."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from llc.control import joint_law
from llc.control.joint_law import MODE_DISABLED, MODE_POSITION, MODE_POSITION_FF, JointCommand, SpringLaw
from llc.latency import LatencyHistogram
from llc.scheduler import TickScheduler

CFG = load_config()
JOINTS = len(CFG.robot.joints)

duty_value = st.one_of(
    st.floats(-5.0, 105.0), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 100.0, 0.5, 99.5, 49.5, 100.0000001, -1e-300, math.nan, math.inf]),
    st.integers(-5, 105), st.sampled_from([True, None, "x"]))


class Fixed:
    """A law giving one (extensor, flexor) duty to every joint."""

    def __init__(self, duty: tuple[object, object]) -> None:
        self.value = duty

    def duty(self, joint: int, tick: int, period: int, raw: object) -> object:
        return self.value


@settings(max_examples=300)
@given(duty_value, duty_value)
def test_the_quantiser_inline_drives_and_records_what_quantise_gives(ext: object, flex: object) -> None:
    sched = TickScheduler.from_config(CFG, Fixed((ext, flex)))  # type: ignore[arg-type]
    ref = TickScheduler.from_config(CFG, Fixed((0.0, 0.0)))
    want = []
    for v in (ext, flex):
        want.append(ref._quantise(v))  # type: ignore[arg-type]
    first = min(sched.plan.joint_first_period)
    joint = sched.plan.joint_first_period.index(first)
    ev, fv = sched.valve_of_joint[joint]
    for tick in range(first + 1):
        sched.step(tick)
    assert sched.frames.filling.duty[ev] == want[0] and sched.frames.filling.duty[fv] == want[1]
    assert type(sched.frames.filling.duty[ev]) is int and type(sched.frames.filling.duty[fv]) is int
    assert (sched.counters.bad_duty, sched.counters.clamped_duty) == (ref.counters.bad_duty,
                                                                      ref.counters.clamped_duty)


def reference_record(h: LatencyHistogram, late_ns: int) -> None:
    """`LatencyHistogram.record` without its on-time shortcut."""
    index = late_ns // 100
    h._bins[index if index < h._last else h._last] += 1
    h.count += 1
    h.total_ns += late_ns
    if late_ns > h.max_ns:
        h.max_ns = late_ns
    if late_ns > h.tick_ns:
        h.overruns += 1


@given(st.lists(st.one_of(st.just(0), st.integers(0, 3_000_000), st.integers(-500, 0)), max_size=60))
def test_the_histogram_s_on_time_case_is_the_general_one(lates: list[int]) -> None:
    mine, ref = LatencyHistogram(125_000), LatencyHistogram(125_000)
    for late in lates:
        mine.record(late)
        reference_record(ref, late)
    assert (mine._bins, mine.count, mine.total_ns, mine.max_ns, mine.overruns) == (
        ref._bins, ref.count, ref.total_ns, ref.max_ns, ref.overruns)


LAW = SpringLaw.from_config(CFG, lambda joint, q: 0.02, CFG.sim.pneumatics.supply_pa)


def reference_command(law: SpringLaw, joint: int, mode: int, q_set: object, stiffness: object,
                      damping: object, tau_ff: object, coactivation: object) -> JointCommand:
    """`command_for`'s general path (every field through `_field`), as before its fast path."""
    name = law._labels[joint]
    lo, hi = law._setpoint_range[joint]
    f = joint_law._field
    return JointCommand(mode, f(name, "q_set", q_set, lo, hi),
                        f(name, "stiffness", stiffness, 0.0, law.max_stiffness),
                        f(name, "damping", damping, 0.0, law.max_damping),
                        f(name, "tau_ff", tau_ff, -law.max_torque, law.max_torque),
                        f(name, "coactivation", coactivation, 0.0, 100.0),
                        f(name, "extensor_duty", 0.0, 0.0, 100.0), f(name, "flexor_duty", 0.0, 0.0, 100.0))


def field(lo: float, hi: float) -> st.SearchStrategy[object]:
    return st.one_of(st.floats(lo - 1.0, hi + 1.0), st.sampled_from([lo, hi, math.nan, math.inf, True]),
                     st.integers(int(lo) - 1, int(hi) + 1))


@settings(max_examples=400)
@given(st.integers(0, JOINTS - 1), st.sampled_from([MODE_DISABLED, MODE_POSITION, MODE_POSITION_FF]),
       st.floats(-0.1, 1.1), field(0.0, 1000.0), field(0.0, 100.0), field(-200.0, 200.0), field(0.0, 100.0))
def test_command_for_s_fast_path_is_the_general_one(joint: int, mode: int, where: float, k: object,
                                                     b: object, ff: object, c: object) -> None:
    lo, hi = LAW._setpoint_range[joint]
    q_set = lo + where * (hi - lo)

    def outcome(make: object) -> object:
        try:
            cmd = make()  # type: ignore[operator]
        except ValueError as exc:
            return str(exc)
        return tuple((type(v), v) for v in cmd)

    got = outcome(lambda: LAW.command_for(joint, mode, q_set=q_set, stiffness=k, damping=b, tau_ff=ff,
                                          coactivation=c))
    want = outcome(lambda: reference_command(LAW, joint, mode, q_set, k, b, ff, c))
    assert repr(got) == repr(want)  # repr: NaN fields compare by what they are
