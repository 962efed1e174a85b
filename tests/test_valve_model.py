"""The valve model (sim_backend/valve.py): the rates derived from the config, the golden
numbers of its docstring, and the analytic `Valve` against the stepped reference."""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from itertools import pairwise

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config.schema import ValveModelConfig
from sim_backend.valve import (
    NEVER,
    SteppedValve,
    Valve,
    ValveParams,
    actual_pulse_train,
    effective_tick,
)

PERIOD_S = 1.0 / 80.0  # 80 Hz PWM
DEFAULT = ValveParams.from_config(ValveModelConfig())
Edges = list[tuple[float, bool]]


def pwm_edges(duty_percent: float, periods: int, period: float = PERIOD_S) -> Edges:
    """CPT edges of a PWM train: on at each period start, off after the duty."""
    edges: Edges = []
    for k in range(periods):
        edges.append((k * period, True))
        edges.append((k * period + duty_percent / 100.0 * period, False))
    return edges


def steady_period(params: ValveParams, duty_percent: float, periods: int = 60) -> list[tuple[float, bool]]:
    """The APT changes within one period long after the start (steady state), as (fraction
    of the period since the period's start, open)."""
    apt = actual_pulse_train(params, pwm_edges(duty_percent, periods), periods * PERIOD_S)
    start, end = (periods - 3) * PERIOD_S, (periods - 2) * PERIOD_S
    return [((t - start) / PERIOD_S, is_open) for t, is_open in apt if start <= t < end]


def params_at(threshold: float) -> ValveParams:
    return ValveParams.from_config(ValveModelConfig(threshold=threshold))


def stepped_trace(params: ValveParams, edges: Sequence[tuple[int, bool]], until: int) -> tuple[
        list[bool], list[float]]:
    """SteppedValve with dt = 1 time unit: (is_open, current) at every grid time 0..until,
    each taken before the edges at that time are applied (edges are at integer times)."""
    valve = SteppedValve(params)
    states, currents = [False], [0.0]
    cpt, e = False, 0
    for n in range(until):
        while e < len(edges) and edges[e][0] <= n:
            cpt = edges[e][1]
            e += 1
        valve.step(cpt, 1.0)
        states.append(valve.is_open)
        currents.append(valve.current)
    return states, currents


# ---- 1. the rates ------------------------------------------------------------------------
def test_from_config_derives_tau_and_discharge_rate_from_the_two_delays() -> None:
    cfg = ValveModelConfig(open_delay_cold_s=0.004, close_delay_full_s=0.001, threshold=0.7)
    p = ValveParams.from_config(cfg)
    assert p.tau == pytest.approx(-0.004 / math.log(1.0 - 0.7), rel=1e-12)
    assert p.tau == pytest.approx(3.322e-3, abs=0.5e-6)  # the docstring's 3.322 ms
    assert p.discharge_rate == pytest.approx(1000.0, rel=1e-12)  # 1 / 1 ms
    assert p.threshold == 0.7
    assert params_at(0.75).tau == pytest.approx(2.885e-3, abs=0.5e-6)
    other = ValveParams.from_config(ValveModelConfig(0.006, 0.002, 0.5))
    assert other.tau == pytest.approx(0.006 / math.log(2.0), rel=1e-12)
    assert other.discharge_rate == pytest.approx(500.0, rel=1e-12)


def test_in_ticks_rescales_time_but_not_the_threshold() -> None:
    t = DEFAULT.in_ticks(8000)
    assert t.tau == pytest.approx(DEFAULT.tau * 8000, rel=1e-12)  # 26.58 ticks
    assert t.discharge_rate == pytest.approx(1000.0 / 8000, rel=1e-12)  # 1/8 per tick
    assert t.threshold == DEFAULT.threshold
    assert t.time_to_open(0.0) == pytest.approx(32.0, abs=1e-9)
    assert t.time_to_empty(1.0) == pytest.approx(8.0, abs=1e-12)


# ---- 2. the two nominal delays -----------------------------------------------------------
def test_cold_open_takes_open_delay_cold_analytic_and_stepped() -> None:
    valve = Valve(DEFAULT)
    valve.switch(0.0, True)
    assert valve.change_time == pytest.approx(0.004, rel=1e-12)
    assert not valve.is_open(0.004 - 1e-9) and valve.is_open(0.004 + 1e-9)
    assert valve.current(0.004) == pytest.approx(0.7, abs=1e-12)
    assert actual_pulse_train(DEFAULT, [(0.0, True)], 1.0) == [(pytest.approx(0.004, rel=1e-12), True)]

    dt = 1e-6
    stepped = SteppedValve(DEFAULT)
    steps = 0
    while not stepped.is_open:
        stepped.step(True, dt)
        steps += 1
    assert abs(steps * dt - 0.004) <= 1.01 * dt


def test_close_from_full_charge_takes_close_delay_full_analytic_and_stepped() -> None:
    valve = Valve(DEFAULT)
    valve.switch(0.0, True)
    valve.switch(1.0, False)  # 1 s of charge: i = 1 - 0.3 e^-301, i.e. 1.0
    assert valve.edge_current == 1.0 and valve.is_open(1.0)
    assert valve.change_time == pytest.approx(1.001, rel=1e-12)
    assert valve.is_open(1.001 - 1e-9) and not valve.is_open(1.001 + 1e-9)
    apt = actual_pulse_train(DEFAULT, [(0.0, True), (1.0, False)], 2.0)
    assert apt == [(pytest.approx(0.004), True), (pytest.approx(1.001, rel=1e-12), False)]

    dt = 1e-6
    stepped = SteppedValve(DEFAULT)
    stepped.step(True, 1.0)  # the step's update is exact, so one long step charges fully
    assert stepped.is_open and stepped.current == 1.0
    steps = 0
    while stepped.is_open:
        stepped.step(False, dt)
        steps += 1
    assert abs(steps * dt - 0.001) <= 1.01 * dt


# ---- 3. the docstring's steady-state numbers at 80 Hz --------------------------------------
def test_half_duty_opens_at_0_320_and_closes_at_0_568() -> None:
    changes = steady_period(DEFAULT, 50)
    assert [s for _, s in changes] == [True, False]
    assert changes[0][0] == pytest.approx(0.320, abs=0.001)
    assert changes[1][0] == pytest.approx(0.568, abs=0.001)
    valve = Valve(DEFAULT)
    valve.switch(0.0, True)
    assert valve.current(PERIOD_S / 2) == pytest.approx(0.848, abs=0.0005)  # "reaches only 0.848"


@pytest.mark.parametrize("duty", [33, 50, 75, 90, 92])  # < 32 % never opens
def test_up_to_92_percent_the_valve_opens_cold_at_0_320(duty: int) -> None:
    changes = steady_period(DEFAULT, duty)
    assert [s for _, s in changes] == [True, False]
    assert changes[0][0] == pytest.approx(0.320, abs=0.001)
    on = duty / 100 * PERIOD_S  # charged from cold for the on-time, then a linear discharge
    closes = (on + (1 - math.exp(-on / DEFAULT.tau)) / DEFAULT.discharge_rate) / PERIOD_S
    assert changes[1][0] == pytest.approx(closes, abs=1e-9)


def test_at_92_percent_the_valve_shuts_0_03_ms_before_the_next_period() -> None:
    (_, _), (close, _) = steady_period(DEFAULT, 92)
    assert (1.0 - close) * PERIOD_S == pytest.approx(0.03e-3, abs=0.005e-3)


@pytest.mark.parametrize(("duty", "opens"), [(93, 0.293), (94, 0.251), (95, 0.203), (96, 0.143), (97, 0.066)])
def test_from_93_percent_the_residual_charge_opens_the_valve_early(duty: int, opens: float) -> None:
    changes = steady_period(DEFAULT, duty)
    # still open (i < threshold) when the CPT comes back on: shut at the period start
    assert changes[0] == (pytest.approx(0.0, abs=1e-9), False)
    assert changes[1][1] is True and changes[1][0] == pytest.approx(opens, abs=0.001)
    assert len(changes) == 2


@pytest.mark.parametrize("duty", [98, 99])
def test_from_98_percent_the_valve_stays_open(duty: int) -> None:
    periods = 60
    apt = actual_pulse_train(DEFAULT, pwm_edges(duty, periods), periods * PERIOD_S)
    assert apt == [(pytest.approx(0.004), True)]  # opens once, cold, and never shuts


def test_at_98_percent_the_charge_never_falls_below_0_744() -> None:
    valve = Valve(DEFAULT)
    lows = []  # the charge at the end of each off-time
    for t, energized in pwm_edges(98, 60):
        if energized and t > 0:
            lows.append(valve.current(t))
        valve.switch(t, energized)
    assert lows[-1] == pytest.approx(0.744, abs=0.0005)  # steady state
    assert min(lows) > DEFAULT.threshold  # also while the charge builds up (0.725 after period 1)


def test_threshold_0_75_numbers() -> None:
    p = params_at(0.75)
    assert steady_period(p, 50)[1][0] == pytest.approx(0.571, abs=0.001)
    assert steady_period(p, 93)[1][0] == pytest.approx(0.293, abs=0.001)
    assert steady_period(p, 97)[1][0] == pytest.approx(0.097, abs=0.001)
    shut, reopen = steady_period(p, 98)
    assert shut == (pytest.approx(0.0, abs=1e-9), False) and reopen[1] is True
    assert reopen[0] * PERIOD_S == pytest.approx(41e-6, abs=1e-6)  # the 41 us blip
    valve = Valve(p)
    for t, energized in pwm_edges(98, 60):
        valve.switch(t, energized)
    assert valve.current(valve.edge_time) == pytest.approx(0.9964, abs=0.0001)  # at the off edge
    assert valve.current(60 * PERIOD_S) == pytest.approx(0.7464, abs=0.0001)  # after the off-time


def test_threshold_window_for_98_open_and_97_not() -> None:
    # What the model computes: 98 % stays open iff (1 - th)(1 - e^(-12.25 ms/tau)) >= 0.25,
    # 97 % stays open iff (1 - th)(1 - e^(-12.125 ms/tau)) >= 0.375, i.e. th in (0.6002, 0.7462).
    # (valve.py's docstring says "about (0.63, 0.749)"; both of its ends are off.)
    def stays_open(th: float, duty: int) -> bool:  # in steady state (th > 0.73 blips in period 1)
        apt = actual_pulse_train(params_at(th), pwm_edges(duty, 80), 80 * PERIOD_S)
        return all(t < 3 * PERIOD_S for t, _ in apt)

    for th in (0.605, 0.63, 0.70, 0.745):
        assert stays_open(th, 98) and not stays_open(th, 97), th
    assert stays_open(0.595, 97)
    assert not stays_open(0.747, 98)


# ---- 4. analytic vs stepped, random CPT ----------------------------------------------------
# Time unit 1 us, so edges and the stepped grid are integers. The delays are moved off that
# grid: with 4.000 ms a CPT pulse of exactly 4000 us ends at the very instant i reaches the
# threshold, and whether it opens is float rounding (4000.0000000000005 in these units).
US = ValveParams.from_config(ValveModelConfig(0.0040003, 0.0010007, 0.7)).in_ticks(1_000_000)
gaps = st.one_of(st.integers(0, 400), st.integers(0, 5000))
cpt_sequences = st.lists(st.tuples(gaps, st.booleans()), min_size=1, max_size=12)


@settings(max_examples=30, deadline=None)
@given(cpt_sequences)
def test_analytic_valve_matches_the_stepped_reference(steps: list[tuple[int, bool]]) -> None:
    edges: list[tuple[int, bool]] = []
    t = 0
    for gap, energized in steps:
        t += gap
        edges.append((t, energized))
    until = t + 5000
    float_edges = [(float(t), e) for t, e in edges]
    apt = actual_pulse_train(US, float_edges, until)
    times = [c for c, _ in apt]
    assert times == sorted(times) and all(a[1] != b[1] for a, b in pairwise(apt))
    states, currents = stepped_trace(US, edges, until)

    def analytic_open(n: int) -> bool:
        i = bisect_right(times, n)
        return apt[i - 1][1] if i else False

    tol = 2.0  # grid steps: the stepped valve sees a change at the first grid time after it
    for n in range(until + 1):
        j = bisect_right(times, n)
        near = min((abs(times[k] - n) for k in (j - 1, j) if 0 <= k < len(times)), default=math.inf)
        if near > tol:
            assert states[n] == analytic_open(n), n
        if n and states[n] != states[n - 1]:
            assert near <= tol, f"stepped APT change at {n} has no analytic change nearby"

    valve, e = Valve(US), 0
    for n in range(until + 1):
        while e < len(edges) and edges[e][0] <= n:
            valve.switch(float(edges[e][0]), edges[e][1])
            e += 1
        assert valve.current(n) == pytest.approx(currents[n], abs=1e-9), n

    # 5. repeating a CPT the valve already has changes nothing
    changing: Edges = []
    for edge in float_edges:
        if edge[1] != (changing[-1][1] if changing else False):
            changing.append(edge)
    assert actual_pulse_train(US, changing, until) == apt


# ---- 5. edge order and repeated CPTs -------------------------------------------------------
def test_edges_out_of_time_order_are_refused() -> None:
    valve = Valve(DEFAULT)
    valve.switch(0.010, True)
    with pytest.raises(ValueError, match="before the previous edge"):
        valve.switch(0.005, False)
    with pytest.raises(ValueError):
        actual_pulse_train(DEFAULT, [(0.0, True), (0.010, False), (0.005, True)], 1.0)


def test_repeating_the_cpt_changes_no_state() -> None:
    valve = Valve(DEFAULT)
    valve.switch(0.0, True)
    valve.switch(0.006, False)
    before = (valve.edge_time, valve.edge_current, valve.energized, valve.open_at_edge, valve.change_time)
    valve.switch(0.0065, False)
    after = (valve.edge_time, valve.edge_current, valve.energized, valve.open_at_edge, valve.change_time)
    assert after == before and valve.change_time != NEVER


def test_zero_length_cpt_gap_or_pulse_on_a_shut_valve_changes_nothing() -> None:
    base = [(0.0, True), (0.008, False)]
    gap = [(0.0, True), (0.002, False), (0.002, True), (0.008, False)]  # charging, not yet open
    pulse = [(0.0, True), (0.008, False), (0.0095, True), (0.0095, False)]  # shut again by then
    expected = [(pytest.approx(0.004), True), (pytest.approx(0.008 + 0.91e-3, abs=1e-9), False)]
    # i(8 ms) = 1 - (1 - th)^2 = 0.91 as 8 ms is twice the cold open delay
    assert actual_pulse_train(DEFAULT, base, 1.0) == expected
    assert actual_pulse_train(DEFAULT, gap, 1.0) == expected
    assert actual_pulse_train(DEFAULT, pulse, 1.0) == expected


def test_re_energizing_an_open_valve_below_threshold_shuts_it_at_once() -> None:
    # The docstring's rule (each phase starts from the current at the switch): even a
    # zero-length CPT pulse snaps an open, discharging valve shut 0.41 ms early (i = 0.41).
    apt = actual_pulse_train(DEFAULT, [(0.0, True), (0.008, False), (0.0085, True), (0.0085, False)], 1.0)
    assert apt == [(pytest.approx(0.004), True), (0.0085, False)]
    apt = actual_pulse_train(DEFAULT, [(0.0, True), (0.008, False), (0.0085, True)], 1.0)
    reopen = 0.0085 + DEFAULT.tau * math.log(0.59 / 0.3)
    assert apt == [(pytest.approx(0.004), True), (0.0085, False), (pytest.approx(reopen, abs=1e-6), True)]


# ---- 6. tick quantisation ------------------------------------------------------------------
def test_effective_tick_of_the_nominal_delays_at_8_khz() -> None:
    ticks = DEFAULT.in_ticks(8000)
    assert effective_tick(ticks.time_to_open(0.0)) == 32
    assert effective_tick(ticks.time_to_empty(1.0)) == 8
    assert effective_tick(31.5) == 31 and effective_tick(31.5 + 1e-9) == 32
    assert effective_tick(31.5 - 1e-9) == 31 and effective_tick(-0.4) == 0


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_effective_tick_is_the_first_tick_whose_midpoint_is_at_or_after_t(t: float) -> None:
    k = effective_tick(t)
    assert k + 0.5 >= t > k - 0.5
