"""The LLC's duty dithering (`llc.duty_dither`, TickScheduler._quantise): sigma-delta of each
valve's fractional duty over its PWM periods, whole percent in every period."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from config.errors import ConfigError
from llc.frames import DISABLED
from llc.laws import Duty
from llc.scheduler import TickScheduler
from tests.reference import PlanLaw, expected_pfm, expected_window_pwm, written_masks

N = 100  # ticks per period
FIRST = 7  # joint 0 (valves 0 and 1) begins its periods at tick 7 (tests/test_golden_traces.py)
JOINTS = len(load_config().robot.joints)


class FloatPlan:
    """Joint 0 gets (ext, flex) = plan[period] (None: disabled), the others are disabled;
    past the plan's end disabled, or `cyclic` from its start again."""

    def __init__(self, plan: Sequence[tuple[float, float] | None], cyclic: bool = False) -> None:
        self.plan = list(plan)
        self.cyclic = cyclic

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        if joint != 0 or not self.plan:
            return None
        if self.cyclic:
            period %= len(self.plan)
        return self.plan[period] if period < len(self.plan) else None


def _sched(law: object, dither: bool, scheme: str = "simple") -> TickScheduler:
    cfg = load_config(None, [f"llc.pulse_scheme={scheme}", f"llc.duty_dither={str(dither).lower()}"])
    return TickScheduler.from_config(cfg, law)  # type: ignore[arg-type]


def _run(sched: TickScheduler, periods: int) -> tuple[list[int], list[tuple[int, int]]]:
    """The written masks and joint 0's logged (ext, flex) duty of each period."""
    masks = [sched.output]
    duties: list[tuple[int, int]] = []
    for tick in range(periods * N + FIRST):
        masks.append(sched.step(tick))
        for rec in sched.frames.drain():
            duties.append((rec.duty[0], rec.duty[1]))
    return masks, duties


def _bits(masks: Sequence[int], valve: int, period: int) -> list[bool]:
    """Valve's bit in the masks written over the period that begins at FIRST + period*N."""
    start = FIRST + period * N + 1
    return [bool(m >> valve & 1) for m in masks[start:start + N]]


held = st.lists(st.tuples(st.floats(0.0, 100.0), st.integers(1, 25)), min_size=1, max_size=4)


@settings(max_examples=40, deadline=None)
@given(held)
def test_driven_duty_averages_to_the_command_within_1_over_n(segments: list[tuple[float, int]]) -> None:
    plan: list[tuple[float, float] | None] = []
    for d, reps in segments:
        plan += [(d, 100.0 - d)] * reps
    sched = _sched(FloatPlan(plan), dither=True)
    masks, duties = _run(sched, len(plan))
    assert len(duties) >= len(plan)
    i = 0
    for d, reps in segments:
        for side, wanted in ((0, d), (1, 100.0 - d)):
            driven = [duties[p][side] for p in range(i, i + reps)]
            assert all(0 <= q <= 100 and abs(q - wanted) < 1.0 for q in driven), (wanted, driven)
            assert abs(sum(driven) / reps - wanted) < 1.0 / reps + 1e-9, (wanted, driven)
            # what the log says is what the valve did: whole percent = energized ticks
            for p, q in zip(range(i, i + reps), driven, strict=True):
                assert sum(_bits(masks, side, p)) == q
        i += reps
    assert all(-0.5 <= r < 0.5 for r in sched._residual)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.none()), max_size=60))
def test_the_quantiser_stays_in_range_and_its_residual_bounded(values: list[float | None]) -> None:
    sched = _sched(FloatPlan([]), dither=True)
    for v in values:
        if v is None:
            sched._residual[0] = 0.0  # what _run_law does for a disabled joint
            continue
        before = sched._residual[0]
        q = sched._quantise(v, 0)
        assert 0 <= q <= 100 and isinstance(q, int)
        assert -0.5 <= sched._residual[0] < 0.5
        if 0.0 < v < 100.0:
            assert abs(q - v) < 1.0 and math.isclose(before + v, q + sched._residual[0], abs_tol=1e-9)
        else:  # 0, 100, NaN, inf, out of range: driven as without dithering, no history
            assert q == sched._quantise(v) and sched._residual[0] == 0.0


def test_a_disabled_period_resets_the_residual_and_drives_nothing() -> None:
    # 30.4 % carries a residual; a disabled period in between starts the sequence afresh
    plan: list[tuple[float, float] | None] = [(30.4, 0.6)] * 3 + [None] + [(30.4, 0.6)] * 3
    sched = _sched(FloatPlan(plan), dither=True)
    masks, duties = _run(sched, len(plan))
    assert duties[:3] == [(30, 1), (31, 0), (30, 1)]
    assert duties[3] == (DISABLED, DISABLED)
    assert not any(_bits(masks, 0, 3)) and not any(_bits(masks, 1, 3))
    assert duties[4:7] == duties[:3]  # the same as from the start: no history kept


def test_nan_and_garbage_never_drive_and_clear_the_residual() -> None:
    # flexor 0.6 % carries up to +0.4 into the NaN period: it must drive 0, not 1
    plan: list[tuple[float, float] | None] = [
        (0.6, 0.4), (float("nan"), float("nan")), (0.4, 0.4), (-3.0, 250.0), (0.0, 100.0), (0.4, 0.4)]
    sched = _sched(FloatPlan(plan), dither=True)
    masks, duties = _run(sched, len(plan))
    assert duties[0] == (1, 0)  # residuals -0.4 and +0.4
    assert duties[1] == (0, 0) and not any(_bits(masks, 0, 1)) and not any(_bits(masks, 1, 1))
    assert duties[2] == (0, 0)  # 0.4 from a zero residual, not 0.4 + 0.4 -> 1 on the flexor
    assert duties[3] == (0, 100)  # clamped
    assert duties[4] == (0, 100)
    assert duties[5] == (0, 0)
    assert sched.counters.bad_duty == 2 and sched.counters.clamped_duty == 2


@pytest.mark.parametrize("scheme", ["simple", "predicted", "pfm"])
def test_dithering_off_is_plain_rounding_and_integer_duties_are_unchanged(scheme: str) -> None:
    """Off: the masks of float duties are those of their whole-percent rounding by the spec's
    reference models (bit for bit, as before dithering existed); on, integer duties give the
    same masks too."""
    cfg = load_config(None, [f"llc.pulse_scheme={scheme}"])
    floats: list[tuple[float, float] | None] = [
        (37.4, 62.6), (0.2, 99.5), (100.0, 99.9), (5.5, 0.0), None, (50.49, 49.51)]
    rounded = [None if p is None else (int(p[0] + 0.5), int(p[1] + 0.5)) for p in floats]
    ticks = 6 * N + 50

    def expected(plan: list[tuple[int, int] | None]) -> list[int]:
        full = [plan] + [[None]] * (JOINTS - 1)
        if scheme == "pfm":
            return expected_pfm(cfg, full, ticks)
        return expected_window_pwm(cfg, full, ticks, cfg.llc.open_delay_ticks if scheme == "predicted" else 0)

    off = written_masks(_sched(FloatPlan(floats, cyclic=True), False, scheme), ticks)
    assert off == expected(rounded)
    on_ints = written_masks(_sched(PlanLaw([rounded] + [[None]] * (JOINTS - 1)), True, scheme), ticks)
    assert on_ints == off
    on_floats = written_masks(_sched(FloatPlan(floats, cyclic=True), True, scheme), ticks)
    assert on_floats != off  # 37.4 % and friends do dither


def test_dithering_is_refused_with_continuous_pwm() -> None:
    with pytest.raises(ConfigError, match="duty_dither"):
        load_config(None, ["llc.pulse_scheme=continuous", "llc.duty_dither=true"])
    assert load_config().llc.duty_dither is False  # the default: off
