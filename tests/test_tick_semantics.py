"""Property tests of the tick semantics of every pulse scheme (docs/TIMING.md)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from config import build_slot_plan, load_config
from llc.laws import ConstantDuty
from llc.scheduler import TickScheduler
from tests.reference import (
    PlanLaw,
    expected_continuous,
    expected_pfm,
    expected_window_pwm,
    on_ticks,
    runs,
    written_masks,
)

CFG = {scheme: load_config(None, [f"llc.pulse_scheme={scheme}"])
       for scheme in ("simple", "predicted", "continuous", "pfm")}
JOINTS = len(CFG["simple"].robot.joints)

duty = st.integers(0, 100)
period_duty = st.one_of(st.tuples(duty, duty), st.none())
duty_plans = st.lists(
    st.lists(period_duty, min_size=1, max_size=6), min_size=JOINTS, max_size=JOINTS
)


def _sched(scheme: str, law: object, extra: list[str] | None = None) -> TickScheduler:
    cfg = load_config(None, [f"llc.pulse_scheme={scheme}", *(extra or [])])
    return TickScheduler.from_config(cfg, law)  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None)
@given(duty_plans)
def test_simple_pwm_windows_match_the_spec(plan: list[list[tuple[int, int] | None]]) -> None:
    ticks = 6 * 100 + 50
    sched = _sched("simple", PlanLaw(plan))
    assert written_masks(sched, ticks) == expected_window_pwm(CFG["simple"], plan, ticks, 0)


@settings(max_examples=60, deadline=None)
@given(duty_plans)
def test_predicted_pwm_windows_match_the_spec(plan: list[list[tuple[int, int] | None]]) -> None:
    ticks = 6 * 100 + 50
    lead = CFG["predicted"].llc.open_delay_ticks
    assert lead == 32  # 4 ms at 8 kHz, from config
    sched = _sched("predicted", PlanLaw(plan))
    assert written_masks(sched, ticks) == expected_window_pwm(CFG["predicted"], plan, ticks, lead)


@settings(max_examples=60, deadline=None)
@given(duty_plans)
def test_pfm_pulses_match_the_spec(plan: list[list[tuple[int, int] | None]]) -> None:
    ticks = 6 * 100 + 50
    sched = _sched("pfm", PlanLaw(plan))
    assert written_masks(sched, ticks) == expected_pfm(CFG["pfm"], plan, ticks)


class TickVaryingLaw:
    """A law whose duty changes every tick: what continuous PWM samples."""

    def __init__(self, table: list[list[int]]) -> None:
        self.table = table  # [valve][tick]

    def duty(self, joint: int, tick: int, period: int, raw: object) -> tuple[float, float]:
        return float(self.table[2 * joint][tick]), float(self.table[2 * joint + 1][tick])


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_continuous_pwm_compares_a_sawtooth_every_tick(seed: int) -> None:
    import random

    rng = random.Random(seed)
    ticks = 3 * 100 + 10
    table = [[rng.randint(0, 100) for _ in range(ticks)] for _ in range(48)]
    sched = _sched("continuous", TickVaryingLaw(table))
    assert written_masks(sched, ticks) == expected_continuous(CFG["continuous"], table, ticks)


@settings(max_examples=40, deadline=None)
@given(duty, st.sampled_from([50, 80, 100]))
def test_constant_duty_gives_exact_run_lengths(d: int, pwm_hz: int) -> None:
    """Steady state: every simple-PWM period is one run of round(d*N/100) ticks starting the
    tick after the period begins; 1 % steps are 1 tick at 80 Hz."""
    n = 8000 // pwm_hz
    extra = [f"llc.pwm_hz={pwm_hz}"]
    if pwm_hz == 100:
        extra.append("llc.slots.spacing=1")  # 42 channels every other tick need 84 of 80 ticks
    sched = _sched("simple", ConstantDuty.uniform(JOINTS, d, 100 - d), extra)
    cfg = load_config(None, extra)
    slots = build_slot_plan(cfg)
    ticks = 5 * n
    masks = written_masks(sched, ticks)
    first = slots.joint_first_period[0]
    bits = [bool(m & 1) for m in masks]
    got = runs(bits[first + 1 : first + 1 + 3 * n])
    on = on_ticks(d, n)
    if on == 0:
        assert got == []
    elif on == n:
        assert got == [(0, 3 * n)]
    else:
        assert got == [(i * n, on) for i in range(3)]
    if pwm_hz == 80:
        assert on == d  # 1 % resolution at 80 Hz


def test_commands_computed_in_tick_k_are_written_at_k_plus_1() -> None:
    sched = _sched("simple", ConstantDuty.uniform(JOINTS, 100, 0))
    first = sched.plan.joint_first_period[0]
    for tick in range(first):
        assert sched.step(tick) & 1 == 0
    assert sched.output & 1 == 0
    # the law runs in tick `first`; its command appears in the mask for first + 1
    assert sched.step(first) & 1 == 1


def test_duty_change_takes_effect_only_at_the_period_start() -> None:
    """An open-loop duty changed mid-period does not alter the running period."""
    from llc.laws import OpenLoopDuty

    cfg = CFG["simple"]
    valves = [(j.extensor_valve, j.flexor_valve) for j in cfg.robot.joints]
    law = OpenLoopDuty(valves)
    open_loop = [True] * len(valves)
    law.publish([20] * 48, open_loop)
    sched = TickScheduler.from_config(cfg, law)
    first = sched.plan.joint_first_period[0]
    masks = []
    for tick in range(first + 350):
        if tick == first + 110:  # 10 ticks into the second period
            law.publish([70] * 48, open_loop)
        masks.append(sched.step(tick))
    bits = [bool(m & 1) for m in masks]  # bits[k] is the mask written at k+1
    got = runs(bits[first:])
    assert got[0] == (0, 20)  # period 0
    assert got[1] == (100, 20)  # period 1 keeps the 20 % it started with
    assert got[2] == (200, 70)  # period 2 runs the new 70 %


def test_continuous_with_constant_input_equals_simple() -> None:
    law = ConstantDuty.uniform(JOINTS, 37, 81)
    a = written_masks(_sched("simple", law), 500)
    b = written_masks(_sched("continuous", law), 500)
    assert a == b


def test_predicted_is_simple_shifted_by_the_open_delay() -> None:
    law = ConstantDuty.uniform(JOINTS, 60, 45)
    ticks = 700
    a = written_masks(_sched("simple", law), ticks)
    b = written_masks(_sched("predicted", law), ticks)
    lead = CFG["predicted"].llc.open_delay_ticks
    start = 300  # past every joint's first (pretension-less) period
    assert b[start : ticks - lead] == a[start + lead : ticks]


def test_predicted_low_duty_is_only_the_pretension() -> None:
    """A duty at or below the open delay: energized for the D ticks before the period only."""
    sched = _sched("predicted", ConstantDuty.uniform(JOINTS, 20, 32))
    first = sched.plan.joint_first_period[0]
    masks = written_masks(sched, first + 400)
    for valve in (0, 1):
        got = runs([bool(m >> valve & 1) for m in masks])
        assert got[0:2] == [(first + 100 + 1 - 32, 32), (first + 200 + 1 - 32, 32)]


def test_pfm_full_rate_is_always_on_and_zero_is_never_on() -> None:
    sched = _sched("pfm", ConstantDuty.uniform(JOINTS, 100, 0))
    masks = written_masks(sched, 1000)
    first = sched.plan.joint_first_period[0]
    width = CFG["pfm"].llc.pfm_pulse_ticks
    ext = [bool(m & 1) for m in masks]
    assert not any(m & 2 for m in masks)
    # the accumulator fills in W ticks, then the pulses abut
    assert runs(ext) == [(first + width + 1, 1000 - first - width - 1)]


def test_pfm_rate_is_proportional_to_duty() -> None:
    sched = _sched("pfm", ConstantDuty.uniform(JOINTS, 25, 50))
    ticks = 8000
    masks = written_masks(sched, ticks)
    width = CFG["pfm"].llc.pfm_pulse_ticks
    ext = runs([bool(m & 1) for m in masks])
    flex = runs([bool(m & 2) for m in masks])
    assert all(length == width for _, length in ext)
    # 25 % of 100 Hz = 25 pulses per second; 50 % = 50
    assert len(ext) in (24, 25)
    assert len(flex) in (49, 50)


def test_law_runs_once_per_period_on_its_phase() -> None:
    law = PlanLaw([[(50, 50)]] * JOINTS)
    sched = _sched("simple", law)
    written_masks(sched, 1000)
    plan = sched.plan
    for joint in range(JOINTS):
        ticks = [t for j, t, _ in law.calls if j == joint]
        first = plan.joint_first_period[joint]
        assert ticks == list(range(first, 999, 100))
        # the law runs the tick after the joint's last sensor was sampled
        assert (first - 1) % 100 == plan.joint_last_sample[joint]


def test_bad_duties_never_drive_a_valve() -> None:
    class Bad:
        def duty(self, joint: int, tick: int, period: int, raw: object) -> tuple[float, float]:
            return (float("nan"), float("inf")) if joint % 2 else (-5.0, 1e9)

    sched = _sched("simple", Bad())
    masks = written_masks(sched, 400)
    odd_joint_bits = sum(3 << (2 * j) for j in range(1, JOINTS, 2))
    assert all(m & odd_joint_bits == 0 for m in masks)
    assert sched.counters.bad_duty > 0
    assert sched.counters.clamped_duty > 0


def test_a_raising_law_disables_its_joint() -> None:
    class Raises:
        def duty(self, joint: int, tick: int, period: int, raw: object) -> tuple[float, float]:
            if joint == 3:
                raise RuntimeError("boom")
            return 100.0, 100.0

    sched = _sched("simple", Raises())
    masks = written_masks(sched, 400)
    assert all(m & (3 << 6) == 0 for m in masks)
    assert sched.counters.law_errors == 4  # periods at ticks 13, 113, 213, 313
    assert masks[-1] & 3 == 3


def test_estop_clears_at_the_next_tick_and_stays_clear() -> None:
    for scheme in CFG:
        sched = _sched(scheme, ConstantDuty.uniform(JOINTS, 100, 100))
        written_masks(sched, 300)
        sched.estop()
        assert sched.output == 0
        assert all(sched.step(t) == 0 for t in range(299, 600))


def test_frames_hold_every_tick_and_every_sample() -> None:
    sched = _sched("simple", ConstantDuty.uniform(JOINTS, 50, 50))
    masks = written_masks(sched, 501)  # ticks 0..499 stepped: 5 frames
    frames = sched.frames.drain()
    assert [f.first_tick for f in frames] == [0, 100, 200, 300, 400]
    flat = [m for f in frames for m in f.valve_mask]
    assert flat == masks[:500]
    for f in frames:
        assert f.samples == 42
        assert sorted(f.adc_channel) == list(range(42))
        assert f.adc_tick == [2 * i for i in range(42)]
        assert f.tick_hz == 8000


def test_a_full_frame_queue_drops_and_counts() -> None:
    sched = _sched("simple", ConstantDuty.uniform(JOINTS, 50, 50), ["llc.frame_queue=3"])
    written_masks(sched, 1001)
    assert sched.frames.pushed == 2
    assert sched.frames.dropped == 8
    assert len(sched.frames.drain()) == 2


def test_same_inputs_same_outputs() -> None:
    law = PlanLaw([[(10, 90), (55, 45), None, (100, 0)]] * JOINTS)
    a = written_masks(_sched("predicted", law), 2000)
    law2 = PlanLaw([[(10, 90), (55, 45), None, (100, 0)]] * JOINTS)
    b = written_masks(_sched("predicted", law2), 2000)
    assert a == b
