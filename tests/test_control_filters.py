"""The LLC's lead compensator and positive load feedback (llc/control/filters.py).

The discrete lead is checked against the continuous C(s) = (s/35 + 1)/(s/85 + 1) of the
seed's section 7.1.3 through H(e^{jwT}) computed here from the published coefficients, and
the time-domain `step` is tied to those coefficients by an independent difference equation,
so neither the analysis nor the implementation can drift alone.
"""

from __future__ import annotations

import cmath
import gc
import itertools
import math
import tracemalloc

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from llc.control.filters import LeadCompensator, LoadFeedback, main

HZ = 80.0  # config llc.pwm_hz
T = 1.0 / HZ
Z, P = 35.0, 85.0
W_M = math.sqrt(Z * P)
NYQUIST = math.pi * HZ


def cont(w: float) -> complex:
    s = 1j * w
    return (s / Z + 1.0) / (s / P + 1.0)


def disc(lead: LeadCompensator, w: float, joint: int = 0) -> complex:
    """H(e^{jwT}) = (b0 + b1 q)/(1 + a1 q), q = e^{-jwT}, from the coefficients alone."""
    b0, b1, a1 = lead.coefficients(joint)
    q = cmath.exp(-1j * w * lead.period_s)
    return (b0 + b1 * q) / (1.0 + a1 * q)


def reference_filter(lead: LeadCompensator, errors: list[float], joint: int = 0) -> list[float]:
    """Direct-form difference equation y = b0 e + b1 e' - a1 y' (state primed at rest)."""
    b0, b1, a1 = lead.coefficients(joint)
    out: list[float] = []
    e_prev = errors[0]
    y_prev = errors[0]  # at rest: y = e
    for e in errors:
        y = b0 * e + b1 * e_prev - a1 * y_prev
        out.append(y)
        e_prev, y_prev = e, y
    return out


def enabled_lead(hz: float = HZ) -> LeadCompensator:
    lead = LeadCompensator(hz)
    lead.enable(0, True)
    return lead


finite = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)


# --- lead: frequency domain ---------------------------------------------------------------


def test_lead_defaults_are_the_seeds_in_rad_per_s_and_off() -> None:
    lead = LeadCompensator(HZ)
    assert lead.joints == 24
    assert lead.period_s == T
    for j in range(24):
        assert lead.params(j) == (35.0, 85.0, W_M)
        assert not lead.enabled(j)


@pytest.mark.parametrize("w", [1.0, 5.0, 10.0, 20.0, 35.0, W_M, 85.0])
def test_lead_frequency_response_matches_continuous_below_nyquist(w: float) -> None:
    lead = LeadCompensator(HZ)
    h, c = disc(lead, w), cont(w)
    assert lead.response(0, w) == pytest.approx(h, rel=1e-12)
    rel = abs(h) / abs(c) - 1.0
    # Measured: -0.06 % at 5, -0.23 % at 10, -0.65 % at 20, -0.83 % at 35, 0.00 % at 54.5,
    # +2.14 % at 85 rad/s (a third of Nyquist).
    assert abs(rel) < (0.01 if w <= W_M + 1e-9 else 0.03)
    assert abs(math.degrees(cmath.phase(h) - cmath.phase(c))) < 0.6


def test_lead_high_frequency_gain_is_p_over_z_at_nyquist() -> None:
    lead = LeadCompensator(HZ)
    assert abs(disc(lead, NYQUIST)) == pytest.approx(P / Z, rel=1e-12)
    for w in (100.0, 150.0, 200.0, 250.0):  # the warp: ahead of C(jw), but never beyond p/z
        assert abs(cont(w)) < abs(disc(lead, w)) <= P / Z * (1.0 + 1e-12)


def test_lead_dc_gain_is_exactly_one() -> None:
    lead = LeadCompensator(HZ)
    assert lead.response(0, 0.0) == 1.0  # structurally: the derivative part vanishes at DC
    b0, b1, a1 = lead.coefficients(0)
    assert (b0 + b1) / (1.0 + a1) == pytest.approx(1.0, abs=1e-15)
    lead.enable(0, True)
    out = [lead.step(0, 0.3) for _ in range(200)]
    assert out[-1] == 0.3  # bit for bit once the transient has decayed
    lead.step(0, -0.7)
    assert [lead.step(0, -0.7) for _ in range(60)][-1] == -0.7


def test_lead_phase_is_positive_with_its_peak_at_sqrt_zp() -> None:
    lead = LeadCompensator(HZ)
    grid = [0.01 * i for i in range(1, 25100)]  # up to Nyquist, 0.01 rad/s apart
    phase = [cmath.phase(disc(lead, w)) for w in grid]
    assert min(phase) > 0.0
    i = max(range(len(grid)), key=phase.__getitem__)
    # Continuous: peak asin((p-z)/(p+z)) = 24.62 deg at sqrt(zp) = 54.54 rad/s. Discrete,
    # pre-warped there: the same value and the same frequency (to the 0.01 rad/s grid).
    assert abs(grid[i] - W_M) <= 0.01
    assert math.degrees(phase[i]) == pytest.approx(math.degrees(math.asin((P - Z) / (P + Z))), abs=1e-5)


def test_plain_tustin_would_move_the_peak_so_the_prewarp_matters() -> None:
    plain = LeadCompensator(HZ, prewarp_rad_s=1e-6)  # k -> 2/T: unwarped bilinear
    grid = [0.01 * i for i in range(4000, 6000)]
    i = max(range(len(grid)), key=lambda n: cmath.phase(disc(plain, grid[n])))
    assert 52.0 < grid[i] < 53.0  # 52.6 rad/s: 2 rad/s off sqrt(zp)


# --- lead: time domain ---------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=2, max_size=80))
def test_lead_step_follows_its_own_coefficients(errors: list[float]) -> None:
    lead = enabled_lead()
    got = [lead.step(0, e) for e in errors]
    want = reference_filter(lead, errors)
    for g, w in zip(got, want, strict=True):
        assert g == pytest.approx(w, rel=1e-9, abs=1e-9)


def test_lead_sinusoid_gain_matches_the_analytic_response() -> None:
    lead = enabled_lead()
    w = 30.0
    out = [lead.step(0, math.sin(w * n * T)) for n in range(2000)]
    tail = out[1000:]
    h = disc(lead, w)
    for n, y in enumerate(tail, start=1000):
        assert y == pytest.approx(abs(h) * math.sin(w * n * T + cmath.phase(h)), abs=1e-9)


def test_lead_step_response_jumps_then_settles_to_one() -> None:
    lead = enabled_lead()
    lead.step(0, 0.0)
    y = [lead.step(0, 1.0) for _ in range(12)]
    # First period: 1.92, the continuous response's mean over that period is 1.88; the
    # instantaneous continuous jump p/z = 2.43 is only reached as T -> 0.
    mean_first = 1.0 + (P / Z - 1.0) * (1.0 - math.exp(-P * T)) / (P * T)
    assert 1.0 < y[0] < P / Z
    assert y[0] == pytest.approx(mean_first, rel=0.03)
    assert all(a > b for a, b in itertools.pairwise(y) if b != 1.0)  # monotone, no ringing
    assert abs(y[4] - 1.0) < 0.01
    assert y[-1] == pytest.approx(1.0, abs=1e-5)


def test_lead_step_response_tends_to_the_continuous_one_as_the_rate_rises() -> None:
    hz = 8000.0
    lead = enabled_lead(hz)
    lead.step(0, 0.0)
    y = [lead.step(0, 1.0) for _ in range(400)]
    assert y[0] == pytest.approx(P / Z, rel=0.005)
    for n in range(1, 400, 7):  # samples of 1 + (p/z - 1) e^{-pt}
        assert y[n] == pytest.approx(1.0 + (P / Z - 1.0) * math.exp(-P * n / hz), rel=0.01)


# --- lead: bumpless switching ------------------------------------------------------------------

Switches = st.lists(st.booleans(), min_size=1, max_size=60)


def change_bound(lead: LeadCompensator, errors: list[float]) -> list[float]:
    """Largest |y[n] - y[n-1]| the input changes can explain, for any on/off schedule.

    With x_n = e_n - e_{n-1}: y_n - y_{n-1} = x_n + (a - 1) d_{n-1} + gc x_n (if on), and
    |d_{n-1}| <= gc * sum a^{n-1-k} |x_k|. Switching only removes x terms, so this is a bound.
    """
    b0, _b1, a1 = lead.coefficients(0)
    a, gc = -a1, b0 - 1.0
    out = [0.0]
    d_bound = 0.0
    for n in range(1, len(errors)):
        x = abs(errors[n] - errors[n - 1])
        out.append((1.0 + gc) * x + (1.0 - a) * d_bound)
        d_bound = a * d_bound + gc * x
    return out


@settings(max_examples=150, deadline=None)
@given(st.lists(finite, min_size=3, max_size=60), Switches)
def test_lead_switching_never_jumps_more_than_the_input_explains(errors: list[float], on: list[bool]) -> None:
    lead = LeadCompensator(HZ)
    y = []
    for n, e in enumerate(errors):
        lead.enable(0, on[n % len(on)])
        y.append(lead.step(0, e))
    bound = change_bound(lead, errors)
    for n in range(1, len(y)):
        assert abs(y[n] - y[n - 1]) <= bound[n] + 1e-12


@settings(max_examples=100, deadline=None)
@given(st.lists(finite, min_size=1, max_size=20), finite, Switches)
def test_lead_switching_alone_never_moves_the_output(
    history: list[float], hold: float, on: list[bool]
) -> None:
    switched, steady = enabled_lead(), enabled_lead()
    for e in [*history, hold]:  # the step onto the held value is an input change: both on
        switched.step(0, e)
        steady.step(0, e)
    for n in range(40):  # error held: toggling must change nothing, bit for bit
        switched.enable(0, on[n % len(on)])
        assert switched.step(0, hold) == steady.step(0, hold)


def test_the_bumpless_bound_catches_a_naive_switch() -> None:
    """A bypass <-> always-running-filter switch jumps by g*h at the switch: the bound fails."""
    lead = enabled_lead()
    errors = [0.1 * n for n in range(10)] + [0.9] * 10  # ramp, then hold
    filtered = reference_filter(lead, errors)
    naive = [filtered[n] if n < 10 else errors[n] for n in range(len(errors))]  # off at n = 10
    bound = change_bound(lead, errors)
    assert abs(naive[10] - naive[9]) > bound[10] + 1e-3
    ours = []
    for n, e in enumerate(errors):
        lead.enable(0, n < 10)
        ours.append(lead.step(0, e))
    assert all(abs(ours[n] - ours[n - 1]) <= bound[n] + 1e-12 for n in range(1, len(errors)))


def test_lead_off_is_the_error_bit_for_bit_and_returns_there_after_disable() -> None:
    lead = LeadCompensator(HZ)
    for e in (0.1, -0.25, 3.0, 0.0, 1e-9):
        assert lead.step(0, e) == e  # never enabled: the plain P law
    lead.enable(0, True)
    for n in range(20):
        lead.step(0, 0.05 * n)
    lead.enable(0, False)
    out = [lead.step(0, 0.05 * (20 + n)) for n in range(60)]
    assert out[0] != 0.05 * 20  # the derivative part decays, it is not cut
    assert out[-1] == 0.05 * 79


def test_lead_retuning_at_run_time_is_bumpless() -> None:
    lead = enabled_lead()
    for n in range(10):
        lead.step(0, 0.1 * n)
    before = lead.step(0, 1.0)
    lead.configure(0, 20.0, 60.0)
    after = lead.step(0, 1.0)
    _b0, _b1, a1 = lead.coefficients(0)
    # Held error: only the decay of the kept derivative part, now at the new pole.
    assert after - 1.0 == pytest.approx((before - 1.0) * -a1, rel=1e-12)


def test_lead_joints_are_independent_and_reset_forgets() -> None:
    lead = LeadCompensator(HZ)
    lead.enable(3, True)
    lead.step(3, 0.0)
    lead.step(4, 0.0)
    assert lead.step(3, 1.0) > 1.5
    assert lead.step(4, 1.0) == 1.0
    lead.reset(3)
    assert lead.step(3, 5.0) == 5.0  # no kick from the forgotten history
    with pytest.raises(IndexError):
        lead.enable(24, True)


# --- lead: stability and bad inputs ---------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(st.lists(finite, min_size=1, max_size=100))
def test_lead_bounded_input_gives_bounded_output(errors: list[float]) -> None:
    lead = enabled_lead()
    bound = lead.bibo_gain(0) * max(abs(e) for e in errors)
    for e in errors:
        assert abs(lead.step(0, e)) <= bound + 1e-12


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=1, max_size=100), Switches)
def test_lead_bounded_input_gives_bounded_output_under_switching(errors: list[float], on: list[bool]) -> None:
    lead = LeadCompensator(HZ)
    bound = lead.bibo_gain(0, switching=True) * max(abs(e) for e in errors)
    for n, e in enumerate(errors):
        lead.enable(0, on[n % len(on)])
        assert abs(lead.step(0, e)) <= bound + 1e-12


def test_switching_can_exceed_the_lti_peak_but_not_the_switched_bound() -> None:
    """Off while the error swings up, on as it swings down: the skipped change breaks the
    telescoping, so the LTI gain 2.84 is not a bound under switching (3.59 is)."""
    lead = LeadCompensator(HZ)
    peak = 0.0
    for e, on in ((1.0, True), (-1.0, True), (1.0, False), (-1.0, True)):
        lead.enable(0, on)
        peak = max(peak, abs(lead.step(0, e)))
    assert lead.bibo_gain(0) < peak <= lead.bibo_gain(0, switching=True)
    assert lead.bibo_gain(0, switching=True) == pytest.approx(3.59, abs=0.01)


def test_lead_bibo_gain_is_the_sum_of_the_impulse_response() -> None:
    lead = enabled_lead()
    lead.step(0, 0.0)
    impulse = [lead.step(0, 1.0)] + [lead.step(0, 0.0) for _ in range(200)]
    assert sum(abs(v) for v in impulse) == pytest.approx(lead.bibo_gain(0), rel=1e-9)
    assert lead.bibo_gain(0) == pytest.approx(2.84, abs=0.01)
    for hz in (50.0, 80.0, 100.0, 1000.0):
        lead = LeadCompensator(hz)
        _b0, _b1, a1 = lead.coefficients(0)
        assert 0.0 <= -a1 < 1.0  # stable, non-ringing pole at every allowed PWM rate


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e7])
def test_lead_refuses_non_finite_input_and_keeps_its_state(bad: float) -> None:
    lead, twin = enabled_lead(), enabled_lead()
    for lf in (lead, twin):
        lf.step(0, 0.0)
        lf.step(0, 0.4)
    with pytest.raises(ValueError, match="joint 0"):
        lead.step(0, bad)
    for e in (0.5, 0.5, -0.1):
        assert lead.step(0, e) == twin.step(0, e)


@pytest.mark.parametrize(
    ("zero", "pole", "prewarp", "match"),
    [
        (85.0, 35.0, None, "0 < zero < pole"),
        (35.0, 35.0, None, "0 < zero < pole"),
        (0.0, 85.0, None, "0 < zero < pole"),
        (math.nan, 85.0, None, "0 < zero < pole"),
        (35.0, 240.0, None, "too close to Nyquist"),
        (35.0, 85.0, 300.0, "Nyquist"),
    ],
)
def test_lead_refuses_bad_parameters(zero: float, pole: float, prewarp: float | None, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LeadCompensator(HZ, zero_rad_s=zero, pole_rad_s=pole, prewarp_rad_s=prewarp)


# --- load feedback ------------------------------------------------------------------------------

forces = st.floats(min_value=-500.0, max_value=500.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(forces, forces, forces), min_size=1, max_size=30))
def test_load_feedback_off_by_default_is_exactly_zero(samples: list[tuple[float, float, float]]) -> None:
    lf = LoadFeedback(HZ)
    lf.configure(2, (1.0, -1.0, 0.5), -0.07)  # configured, gain left at 0
    for fx, fy, fz in samples:
        for j in (0, 2):
            out = lf.step(j, fx, fy, fz)
            assert out == 0.0 and math.copysign(1.0, out) == 1.0
    assert lf.gain(0) == 0.0


@pytest.mark.parametrize("g", [0.0, 0.3, 1.0])
def test_load_feedback_accepts_gains_in_zero_to_one(g: float) -> None:
    lf = LoadFeedback(HZ, tau_s=0.0)
    lf.configure(5, (0.0, 0.0, 1.0), 0.05, gain=g)
    assert lf.gain(5) == g
    assert lf.step(5, 3.0, 4.0, 20.0) == pytest.approx(g * 0.05 * 20.0, abs=0.0)


@pytest.mark.parametrize("g", [1.0000001, 1.5, -0.01, math.nan, math.inf])
def test_load_feedback_refuses_gains_outside_zero_to_one_naming_the_joint(g: float) -> None:
    lf = LoadFeedback(HZ)
    lf.configure(5, (0.0, 0.0, 1.0), 0.05, gain=0.4)
    with pytest.raises(ValueError, match=r"joint 5: .*G_f"):
        lf.set_gain(5, g)
    with pytest.raises(ValueError, match="joint 6"):
        lf.configure(6, (0.0, 0.0, 1.0), 0.05, gain=g)
    assert lf.gain(5) == 0.4  # the refused command changed nothing


def test_load_feedback_projects_on_the_normalised_direction() -> None:
    lf = LoadFeedback(HZ, tau_s=0.0)
    lf.configure(1, (3.0, 0.0, 4.0), 0.1, gain=0.5)
    assert lf.direction(1) == pytest.approx((0.6, 0.0, 0.8))
    assert lf.step(1, 10.0, 99.0, 5.0) == pytest.approx(0.5 * 0.1 * (6.0 + 4.0))
    assert lf.step(1, -4.0, 7.0, 3.0) == pytest.approx(0.0, abs=1e-12)  # orthogonal force
    lf.configure(1, (3.0, 0.0, 4.0), -0.1, gain=0.5)  # the lever's sign flips the torque
    assert lf.step(1, 10.0, 0.0, 5.0) == pytest.approx(-0.5)


@pytest.mark.parametrize("d", [(0.0, 0.0, 0.0), (math.nan, 0.0, 1.0), (math.inf, 0.0, 0.0), (1.0, 0.0)])
def test_load_feedback_refuses_bad_directions(d: tuple[float, ...]) -> None:
    lf = LoadFeedback(HZ)
    with pytest.raises(ValueError, match="joint 9"):
        lf.configure(9, d, 0.05)


def test_load_feedback_filter_step_has_the_configured_time_constant() -> None:
    for hz, tau in ((80.0, 0.005), (80.0, 0.05), (1000.0, 0.005)):
        lf = LoadFeedback(hz, tau_s=tau)
        lf.configure(0, (0.0, 0.0, 1.0), 1.0, gain=1.0)
        lf.step(0, 0.0, 0.0, 0.0)  # seed at rest
        y = [lf.step(0, 0.0, 0.0, 10.0) / 10.0 for _ in range(200)]
        for n in (0, 1, 4):  # samples of 1 - e^{-t/tau}
            assert y[n] == pytest.approx(1.0 - math.exp(-(n + 1) / hz / tau), rel=1e-12)
        assert -(1.0 / hz) / math.log(1.0 - y[0]) == pytest.approx(tau, rel=1e-9)
        assert y[-1] == pytest.approx(1.0)
    assert LoadFeedback(80.0).alpha == pytest.approx(1.0 - math.exp(-2.5))  # 5 ms at 80 Hz


def test_load_feedback_seeds_on_the_first_sample_and_after_reset() -> None:
    lf = LoadFeedback(HZ, tau_s=0.05)
    lf.configure(0, (0.0, 0.0, 1.0), 1.0, gain=1.0)
    assert lf.step(0, 0.0, 0.0, 40.0) == 40.0  # an already loaded leg: no ramp from 0 N
    lf.step(0, 0.0, 0.0, 0.0)
    lf.reset(0)
    assert lf.step(0, 0.0, 0.0, 25.0) == 25.0


def test_load_feedback_gain_slew_ramps_switching_on() -> None:
    lf = LoadFeedback(HZ, tau_s=0.0, gain_slew_per_s=4.0)  # 0 -> 1 in 0.25 s = 20 periods
    lf.configure(0, (0.0, 0.0, 1.0), 1.0)
    lf.set_gain(0, 1.0)
    out = [lf.step(0, 0.0, 0.0, 10.0) for _ in range(25)]
    assert out[0] == pytest.approx(10.0 * 4.0 * T)
    assert all(b - a <= 10.0 * 4.0 * T + 1e-12 for a, b in itertools.pairwise(out))
    assert out[19] == out[24] == 10.0
    lf.set_gain(0, 0.0)
    assert [lf.step(0, 0.0, 0.0, 10.0) for _ in range(21)][-1] == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -2e6])
def test_load_feedback_refuses_bad_force_and_keeps_its_state(bad: float) -> None:
    lf = LoadFeedback(HZ, tau_s=0.02)
    lf.configure(4, (0.0, 0.0, 1.0), 0.05, gain=0.5)
    lf.step(4, 0.0, 0.0, 30.0)
    before = lf.filtered_force(4)
    with pytest.raises(ValueError, match="joint 4"):
        lf.step(4, 0.0, bad, 30.0)
    assert lf.filtered_force(4) == before


def test_load_feedback_refuses_bad_time_constant() -> None:
    for tau in (-0.001, math.nan, math.inf):
        with pytest.raises(ValueError, match="time constant"):
            LoadFeedback(HZ, tau_s=tau)
    assert LoadFeedback(HZ, tau_s=0.0).alpha == 1.0


# --- real-time -----------------------------------------------------------------------------------


def test_steps_allocate_nothing_that_survives_a_call() -> None:
    lead, lf = enabled_lead(), LoadFeedback(HZ)
    lf.configure(0, (0.0, 0.0, 1.0), 0.05, gain=0.5)
    for n in range(100):  # warm up
        lead.step(0, 0.001 * n)
        lf.step(0, 1.0, 2.0, 0.001 * n)
    import threading

    import llc.control.filters as filters_module

    # what the filters' own code holds (another thread of the process, a pytest-xdist worker's
    # channel, allocates meanwhile: counted apart)
    own = [tracemalloc.Filter(True, filters_module.__file__)]
    alone = threading.active_count() == 1
    # garbage of earlier tests in this process (a worker runs many) is collected now, not by a
    # collection the loop's temporaries trigger, whose finalizers would allocate in the window
    gc.collect()
    gc.disable()
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot().filter_traces(own)
        tracemalloc.reset_peak()
        base, _ = tracemalloc.get_traced_memory()
        for n in range(5000):
            lead.step(0, 0.001 * n)
            lf.step(0, 1.0, 2.0, 0.001 * n)
        now, peak = tracemalloc.get_traced_memory()
        after = tracemalloc.take_snapshot().filter_traces(own)
    finally:
        tracemalloc.stop()
        gc.enable()
    grown = sum(stat.size_diff for stat in after.compare_to(before, "filename"))
    assert grown < 512  # a handful of boxed floats at most, no growth
    if alone:  # the peak is the whole process's: only meaningful with no other thread
        assert now - base < 512 and peak - base < 1024


def test_cost_report_runs(capsys: pytest.CaptureFixture[str]) -> None:
    main(calls=200, repeats=3)
    out = capsys.readouterr().out
    assert "LeadCompensator.step" in out and "LoadFeedback.step" in out and "µs" in out
