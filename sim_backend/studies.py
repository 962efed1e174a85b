"""Reproductions of the seed's section 6.2 studies (`robot3 study`): pure computation, no plots.

Every function returns a JSON-ready dict (the `--json` figures of CONTRACTS.md); the plots
live in `tools/study_cmd.py`.

`valve_timing` (Figure 31)
    The valve model (`sim_backend.valve`, Figure 36, times in seconds, not tick-quantised)
    driven by simple PWM at `cfg.llc.pwm_hz`: energized at kT, de-energized at kT + dT
    (d = duty/100, T = 1/pwm_hz), for `periods` periods from cold. The figures are those of
    the second-to-last period k (steady state), as fractions of T after that period's
    energize command at kT:

    - `open`: the instant the valve opens in [kT, (k+1)T).
    - `close`: the first instant after that opening at which it closes. It may lie at or
      beyond 1.0: from 93 % to 97 % the valve is still open (discharging) when the next
      energize command comes, but with its current below threshold, so the model shuts it
      AT that command (close = 1.0 exactly) and it re-opens early (0.293 .. 0.066).
    - Both `null` when the period has no opening: below the open delay (d < 32 % at 80 Hz;
      at exactly 32 % the 4 ms pulse ties with the open delay and the valve opens for the
      0.7 ms its discharge takes), and from 98 % on, where the valve never closes in steady
      state: it stays open, so it has neither an open nor a close event (at 100 % the CPT
      never drops at all). This is the contract's "null where the valve never opens or never
      closes" read literally: a valve that stays open never opens either.

`valve_curve` (Figure 13, Eq. (20))
    One chamber, extensor only, the mass held still (so the steady-state force is the mean
    chamber pressure, F/F_max = p/p_supply): the LLC's own pulse engine (`simple` at 50 Hz
    by default, whole-percent duties, tick-quantised edges) -> the valve model -> the
    chamber model of Figure 38 (open: 50/(s+50) toward supply; shut: 30/(s+30) toward 0),
    integrated exactly and averaged over whole periods after settling. Eq. (20),
    F = a / (1 + exp(b - c D)) - e (seed: a = 1.03, b = 4.3, c = 0.1, e = 0.13), is fitted by
    Levenberg-Marquardt (`sigmoid`) to the points from `zero_force_duty` up (Eq. (20) is
    only used for F >= 0 in the seed, and its -e offset cannot follow a flat run of zeros),
    and also to all points 0..100 (`sigmoid_all_points`); each with `zero_duty`, where the
    fitted curve crosses F = 0 (the seed's own Eq. (20) crosses at 23.6 %: its "about 23 %").

    The model's curve above its onset is concave, with no inflection: the chamber's mean
    pressure rises fastest right after the onset and saturates. A sigmoid can follow that
    only with its upper half, so the fit from the onset up runs to large a and e (a ~ 54,
    e ~ 52, b < 0: F ~ (a - e) - a e^(b - c D), an exponential saturation), which is the
    honest least-squares answer, not a failure; the all-points fit keeps a sigmoid-like
    shape (a ~ 1.35) at the price of a larger residual and a zero crossing far below the
    onset. The seed's measured curve is a true sigmoid (slow onset from ~23 %, steepest near
    43 %): the missing dead volume and friction above are also what round its foot.

    What the model gives against the seed: at 50 Hz (T = 20 ms) the 4 ms open delay is
    20 % of the period, so below 20 % the valve never opens and the force is exactly 0; at
    20 % (a 32-tick = 4 ms pulse, the tie) it opens for the 0.7 ms of its discharge and gives
    a few % of F_max. So the model's `zero_force_duty` is 19 %, not the seed's ~23 %. The
    model has nothing that eats short pulses beyond the open delay: no dead volume in the
    lines and chamber to fill before the rod feels force, no seal friction / break-away
    force, no partial (throttled) opening of the shutter while it travels. Those are what
    move the real valve's force onset 3-4 % (0.6-0.8 ms) later. The model's curve also
    jumps above 98 %, where the 0.3 ms off-time no longer lets the valve shut (the seed's
    "small region above 95 % where the forces climb more steeply").

`pulse_schemes` (Figures 37-39)
    The open-loop frequency response of the rig (`sim_backend.rig_hal`, joint 0 only,
    the other joints commanded 0 %) driven through `TickScheduler` + `TickLoop` on the
    `VirtualClock` by each pulse scheme. As in the seed, each scheme's own valve curve (the
    `valve_curve` computation with that scheme's engine) is inverted into a look-up table,
    and the law commands normalised forces, antagonistically:

        extensor F_e = 0.5 + A sin(w t),  flexor F_f = 0.5 - A sin(w t)   (t = law tick)

    so that every scheme has the same static gain and the magnitudes match at low
    frequency; the schemes differ in phase. The pot of joint 0 is sampled every
    `sample_ticks` ticks after a settling time; a least-squares sine at the drive frequency
    gives amplitude and phase. `magnitude` is that amplitude over the static amplitude
    A (1 + r) (r = flexor/extensor area; positions in units of the full-force deflection);
    `phase_deg` is unwrapped along frequency, lag negative.

    The schemes: simple PWM at 50 and 100 Hz, continuous and predicted PWM at 50 Hz, PFM with
    10 ms and 5 ms pulses. The PFM engine takes the law's duty as the pulse rate (d % of the
    saturation rate 1/W: 100 Hz for 10 ms, 200 Hz for 5 ms, so the input is clipped there as
    in the seed); its law runs once per PWM period, which the PFM keys run at 100 Hz, the
    highest `llc.pwm_hz` the config allows, as the closest to the seed's PFM whose input is
    sampled whenever a pulse is generated.

    What the model gives against the seed's Figure 39 (default run, phase at 20 Hz):
    continuous 50 Hz -247 deg lags least, then predicted 50 Hz -300 and simple 100 Hz -302
    (pretensioning recovers the 4 ms open delay, 29 deg at 20 Hz, about what doubling the
    PWM rate buys), then simple 50 Hz -329 and both PFM -328. The seed's ordering of the PWM
    schemes is reproduced; its PFM does better than comparable-rate simple PWM and about as
    well as 100 Hz simple PWM, while here PFM sits with 50 Hz simple PWM: the engine's
    integrate-and-fire holds a rate change until the accumulator reaches the next fire
    (half the inter-pulse interval on average, ~10 ms at 50 % for 10 ms pulses) on top of
    the law's 10 ms update, and the seed's Simulink PFM evidently did not. 5 ms pulses gain
    nothing here because the law's 100 Hz update, not the pulse, limits the input rate.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast, get_args

import numpy as np
import numpy.typing as npt

from config.schema import LlcConfig, PulseScheme, Robot3Config
from sim_backend.valve import ValveParams, actual_pulse_train

Array = npt.NDArray[np.float64]

SEED_SIGMOID = {"a": 1.03, "b": 4.3, "c": 0.1, "e": 0.13}  # Eq. (20)
SEED_ZERO_FORCE_DUTY = 23.0  # % at 50 Hz (Eq. (21) discussion)

# Figure 39's schemes: key -> (llc.pulse_scheme, llc.pwm_hz, llc.pfm_pulse_s or None = config's)
SCHEMES: dict[str, tuple[str, int, float | None]] = {
    "simple_50": ("simple", 50, None),
    "simple_100": ("simple", 100, None),
    "continuous_50": ("continuous", 50, None),
    "predicted_50": ("predicted", 50, None),
    "pfm_10ms": ("pfm", 100, 0.010),
    "pfm_5ms": ("pfm", 100, 0.005),
}

DEFAULT_FREQS_HZ = tuple(float(f) for f in np.round(np.geomspace(0.5, 20.0, 10), 3))


# ---- valve-timing (Figure 31) -------------------------------------------------------------
def valve_timing(cfg: Robot3Config, duties: Iterable[int] = range(1, 101),
                 pwm_hz: int | None = None, periods: int = 12) -> dict[str, Any]:
    """Steady-state actual open/close times per commanded duty (see the module docstring)."""
    hz = cfg.llc.pwm_hz if pwm_hz is None else pwm_hz
    params = ValveParams.from_config(cfg.valve_model)
    period = 1.0 / hz
    points = []
    for duty in duties:
        if not 0 <= duty <= 100:
            raise ValueError(f"duty {duty} outside 0..100")
        opened, closed = _steady_open_close(params, period, duty / 100.0, periods)
        points.append({"duty": duty, "open": opened, "close": closed})
    return {"pwm_hz": hz, "points": points}


def _steady_open_close(params: ValveParams, period: float, fraction: float,
                       periods: int) -> tuple[float | None, float | None]:
    edges: list[tuple[float, bool]] = []
    for k in range(periods):
        if fraction > 0.0:
            edges.append((k * period, True))
        if 0.0 < fraction < 1.0:
            edges.append((k * period + fraction * period, False))
    events = actual_pulse_train(params, edges, periods * period)
    k = periods - 2
    start, end = k * period, (k + 1) * period
    tol = 1e-9 * period
    for i, (t, is_open) in enumerate(events):
        if is_open and start - tol <= t < end - tol:
            opened = (t - start) / period
            closed = next(((tc - start) / period for tc, o in events[i + 1:] if not o), None)
            return round(opened, 6), None if closed is None else round(closed, 6)
    return None, None


# ---- the chamber behind one valve, driven by a pulse engine ---------------------------------
def cpt_edges(scheme: str, ticks_per_period: int, duty: int, ticks: int,
              open_delay_ticks: int = 0, pfm_pulse_ticks: int = 1) -> list[tuple[float, bool]]:
    """The commanded pulse train of one valve whose law asks `duty` % every period (period
    phase 0), as the LLC's engine for `scheme` produces it over `ticks` ticks: (tick, on)
    edges, an edge at tick k+1 for the mask computed in tick k."""
    from llc.pulse import PulseEngine, PulseFrequency, SawtoothPWM, WindowPWM

    n = ticks_per_period
    engine: PulseEngine
    if scheme == "simple":
        engine = WindowPWM(n, 1, 0)
    elif scheme == "predicted":
        engine = WindowPWM(n, 1, open_delay_ticks)
    elif scheme == "continuous":
        engine = SawtoothPWM(n, 1, [0])
    elif scheme == "pfm":
        engine = PulseFrequency(n, 1, pfm_pulse_ticks)
    else:
        raise ValueError(f"unknown pulse scheme {scheme!r}")
    every = engine.every_tick
    edges: list[tuple[float, bool]] = []
    state = 0
    for k in range(ticks):
        engine.begin_tick(k)
        if every or k % n == 0:
            engine.set_duty(k, 0, duty)
        mask = engine.end_tick(k) & 1
        if mask != state:
            state = mask
            edges.append((float(k + 1), bool(mask)))
    return edges


def mean_pressure(params: ValveParams, edges: Sequence[tuple[float, bool]], t_from: float,
                  t_to: float, inflate: float, exhaust: float) -> float:
    """Mean chamber pressure (fraction of supply) over [t_from, t_to] of a vented chamber
    fed from t = 0 through a cold valve driven by `edges` (Figure 38, integrated exactly).
    Times and rates in one unit (e.g. ticks and 1/tick)."""
    changes = actual_pulse_train(params, edges, t_to)
    p, t, is_open, area = 0.0, 0.0, False, 0.0
    for tc, o in [*changes, (t_to, False)]:
        tc = min(tc, t_to)
        target, rate = (1.0, inflate) if is_open else (0.0, exhaust)
        # split the segment [t, tc] at t_from: only the part after t_from is averaged
        if t < t_from < tc:
            p = target + (p - target) * math.exp(-rate * (t_from - t))
            t = t_from
        h = tc - t
        if h > 0.0:
            decay = math.exp(-rate * h)
            if t >= t_from:
                area += target * h + (p - target) * (1.0 - decay) / rate
            p = target + (p - target) * decay
            t = tc
        is_open = o
    return area / (t_to - t_from)


def scheme_valve_curve(cfg: Robot3Config, scheme: str, pwm_hz: int, pfm_pulse_s: float | None = None,
                       duties: Iterable[int] = range(101), settle_s: float = 0.3,
                       window_s: float = 0.3) -> list[tuple[int, float]]:
    """Steady-state F/F_max of one chamber per commanded duty under one pulse scheme (the
    mass held still: F/F_max is the mean pressure fraction). Averaged over whole periods of
    the train: PWM periods, or for PFM the integer pattern's repeat, 100 W / gcd(d, 100 W)."""
    llc = _llc(cfg, scheme, pwm_hz, pfm_pulse_s)
    tick_hz = llc.tick_hz
    n = llc.ticks_per_period
    params = ValveParams.from_config(cfg.valve_model).in_ticks(tick_hz)
    inflate, exhaust = cfg.rig.inflate_rate / tick_hz, cfg.rig.exhaust_rate / tick_hz
    settle = math.ceil(settle_s * tick_hz / n) * n
    out = []
    for duty in duties:
        if scheme == "pfm":
            w = llc.pfm_pulse_ticks
            repeat = 100 * w // math.gcd(max(duty, 1), 100 * w)
            repeat = math.lcm(repeat, n)
        else:
            repeat = n
        window = max(1, math.ceil(window_s * tick_hz / repeat)) * repeat
        edges = cpt_edges(scheme, n, duty, settle + window + 1, llc.open_delay_ticks,
                          llc.pfm_pulse_ticks)
        out.append((duty, mean_pressure(params, edges, settle, settle + window, inflate, exhaust)))
    return out


def _llc(cfg: Robot3Config, scheme: str, pwm_hz: int, pfm_pulse_s: float | None) -> LlcConfig:
    if scheme not in get_args(PulseScheme):
        raise ValueError(f"unknown pulse scheme {scheme!r}")
    return dataclasses.replace(
        cfg.llc, pulse_scheme=cast(PulseScheme, scheme), pwm_hz=pwm_hz,
        pfm_pulse_s=cfg.llc.pfm_pulse_s if pfm_pulse_s is None else pfm_pulse_s,
    )


def scheme_config(cfg: Robot3Config, key: str) -> Robot3Config:
    """`cfg` with llc.pulse_scheme / pwm_hz / pfm_pulse_s of one of Figure 39's `SCHEMES`
    (as `--set` would, re-validated by the dataclasses' checks).

    The default slot layout (one channel every other tick, the seed's 4 kHz peak) needs 84
    ticks and does not fit the 80-tick frame of 100 Hz; there, and only when the layout
    does not fit, the channels are packed one per tick (`llc.slots.spacing = 1`)."""
    from config.errors import ConfigError
    from config.slots import build_slot_plan

    scheme, hz, pulse = SCHEMES[key]
    out = dataclasses.replace(cfg, llc=_llc(cfg, scheme, hz, pulse))
    try:
        build_slot_plan(out)
    except ConfigError:
        if out.llc.slots.table:
            raise
        slots = dataclasses.replace(out.llc.slots, spacing=1)
        out = dataclasses.replace(out, llc=dataclasses.replace(out.llc, slots=slots))
    return out


# ---- valve-curve (Figure 13, Eq. (20)) -----------------------------------------------------
def sigmoid(duty: Array | float, a: float, b: float, c: float, e: float) -> Array:
    """Eq. (20): F/F_max = a / (1 + exp(b - c D)) - e."""
    d = np.asarray(duty, dtype=np.float64)
    return np.asarray(a / (1.0 + np.exp(b - c * d)) - e, dtype=np.float64)


def fit_sigmoid(duty: Sequence[float] | Array, force: Sequence[float] | Array,
                start: Sequence[float] = (1.03, 4.3, 0.1, 0.13),
                iterations: int = 200) -> dict[str, float]:
    """Least-squares (a, b, c, e) of Eq. (20) by Levenberg-Marquardt, started from `start`
    and from a few rescaled starts; the best fit, with its RMS residual."""
    x = np.asarray(duty, dtype=np.float64)
    y = np.asarray(force, dtype=np.float64)
    if x.size < 4:
        raise ValueError("need at least 4 points to fit Eq. (20)")
    best: tuple[float, Array] | None = None
    a0, b0, c0, e0 = (float(v) for v in start)
    for scale in (1.0, 0.5, 2.0, 1.5, 0.75):
        # rescaling c keeps the midpoint b/c where it was
        p, cost = _levenberg_marquardt(x, y, np.array([a0, b0 * scale, c0 * scale, e0]), iterations)
        if best is None or cost < best[0]:
            best = (cost, p)
    assert best is not None
    cost, p = best
    return {"a": float(p[0]), "b": float(p[1]), "c": float(p[2]), "e": float(p[3]),
            "rms": math.sqrt(cost / x.size)}


def _levenberg_marquardt(x: Array, y: Array, p: Array, iterations: int) -> tuple[Array, float]:
    def residual(q: Array) -> Array:
        return sigmoid(x, float(q[0]), float(q[1]), float(q[2]), float(q[3])) - y

    r = residual(p)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(iterations):
        s = 1.0 / (1.0 + np.exp(np.clip(p[1] - p[2] * x, -700.0, 700.0)))
        ds = p[0] * s * (1.0 - s)
        jac = np.column_stack([s, -ds, ds * x, -np.ones_like(x)])
        g = jac.T @ r
        h = jac.T @ jac
        improved = False
        while lam < 1e12:
            step = np.linalg.solve(h + lam * np.diag(np.diag(h) + 1e-12), -g)
            q = p + step
            rq = residual(q)
            cq = float(rq @ rq)
            if np.isfinite(cq) and cq < cost:
                p, r, improved = q, rq, True
                done = cost - cq <= 1e-15 * max(cost, 1e-300)
                cost = cq
                lam = max(lam / 3.0, 1e-12)
                break
            lam *= 4.0
        if not improved or done:
            break
    return p, cost


def sigmoid_zero(p: dict[str, float]) -> float | None:
    """The duty at which Eq. (20) with parameters `p` crosses zero force (None if never)."""
    ratio = p["a"] / p["e"] - 1.0 if p["e"] > 0.0 else -1.0
    if ratio <= 0.0 or p["c"] == 0.0:
        return None
    return (p["b"] - math.log(ratio)) / p["c"]


def valve_curve(cfg: Robot3Config, pwm_hz: int = 50, duties: Iterable[int] = range(101),
                epsilon: float = 1e-3) -> dict[str, Any]:
    """Figure 13 from the model: steady-state F/F_max vs duty under simple PWM at `pwm_hz`,
    `zero_force_duty` (the highest duty below the first whose force exceeds `epsilon`), and
    Eq. (20) fitted to the points from there up."""
    curve = scheme_valve_curve(cfg, "simple", pwm_hz, duties=duties)
    points = [{"duty": d, "force": round(f, 6)} for d, f in curve]
    first = next((i for i, (_, f) in enumerate(curve) if f > epsilon), None)
    if first is None:
        zero = curve[-1][0]
        fitted = curve
    else:
        zero = curve[first - 1][0] if first > 0 else curve[0][0] - 1
        fitted = curve[max(first - 1, 0):]
    fit: dict[str, Any] | None = None
    if len(fitted) >= 4:
        params = fit_sigmoid([d for d, _ in fitted], [f for _, f in fitted])
        fit = {**params, "zero_duty": sigmoid_zero(params)}
    fit_all: dict[str, Any] | None = None
    if len(curve) >= 4:
        params = fit_sigmoid([d for d, _ in curve], [f for _, f in curve])
        fit_all = {**params, "zero_duty": sigmoid_zero(params)}
    return {
        "pwm_hz": pwm_hz,
        "zero_force_duty": zero,
        "zero_force_epsilon": epsilon,
        "points": points,
        "sigmoid": fit,
        "sigmoid_all_points": fit_all,
        "sigmoid_form": "F/F_max = a / (1 + exp(b - c*D)) - e",
        "sigmoid_fit_from_duty": fitted[0][0] if fitted else None,
        "seed_sigmoid": {**SEED_SIGMOID, "zero_duty": sigmoid_zero(SEED_SIGMOID)},
        "seed_zero_force_duty": SEED_ZERO_FORCE_DUTY,
    }


# ---- pulse-schemes (Figures 37-39) ---------------------------------------------------------
@dataclass(frozen=True)
class InverseCurve:
    """Desired F/F_max -> duty (%), a table over 0..1 in `steps` steps (fast in the tick)."""

    table: tuple[float, ...]
    steps: int

    @classmethod
    def from_curve(cls, curve: Sequence[tuple[int, float]], steps: int = 2000) -> InverseCurve:
        duties = np.array([d for d, _ in curve], dtype=np.float64)
        forces = np.maximum.accumulate(np.array([f for _, f in curve], dtype=np.float64))
        # strictly increasing abscissae: of a flat run keep its highest duty
        keep = np.append(forces[1:] > forces[:-1], True)
        fs, ds = forces[keep], duties[keep]
        grid = np.linspace(0.0, 1.0, steps + 1)
        table = np.interp(grid, fs, ds)
        return cls(tuple(float(v) for v in table), steps)

    def duty(self, force: float) -> float:
        i = int(force * self.steps + 0.5)
        return self.table[0 if i < 0 else self.steps if i > self.steps else i]


class ForceSineLaw:
    """Joint `joint`: antagonistic normalised forces 0.5 +- A sin(2 pi f t) through each
    chamber's inverse valve curve; every other joint 0 %."""

    def __init__(self, inverse: InverseCurve, amplitude: float, freq_hz: float, tick_hz: int,
                 joint: int = 0) -> None:
        self.inverse = inverse
        self.amplitude = amplitude
        self.omega_per_tick = 2.0 * math.pi * freq_hz / tick_hz
        self.joint = joint

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> tuple[float, float]:
        if joint != self.joint:
            return 0.0, 0.0
        s = self.amplitude * math.sin(self.omega_per_tick * tick)
        duty = self.inverse.duty
        return duty(0.5 + s), duty(0.5 - s)


def fit_sine(t: Array, y: Array, freq_hz: float) -> tuple[float, float]:
    """Least-squares y ~ c + a sin(w t) + b cos(w t): (amplitude, phase in rad), y = R sin(w t + phase)."""
    w = 2.0 * math.pi * freq_hz
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, y, rcond=None)
    return math.hypot(a, b), math.atan2(b, a)


def frequency_response(cfg: Robot3Config, inverse: InverseCurve, freq_hz: float, amplitude: float,
                       settle_s: float = 0.5, min_measure_s: float = 0.6,
                       sample_ticks: int = 8) -> tuple[float, float]:
    """One scheme (as `cfg` sets it) at one frequency on the rig: (magnitude, phase rad)."""
    from llc.clock import VirtualClock
    from llc.runner import TickLoop
    from llc.scheduler import TickScheduler
    from sim_backend.rig_hal import RigHal

    tick_hz = cfg.llc.tick_hz
    law = ForceSineLaw(inverse, amplitude, freq_hz, tick_hz)
    sched = TickScheduler.from_config(cfg, law)
    hal = RigHal.from_config(cfg)
    clock = VirtualClock(tick_hz, epoch_ns=0)
    hal.open(clock)
    try:
        loop = TickLoop(sched, hal, clock)
        joint = hal.plant.joints[0]
        cycles = max(1, math.ceil(min_measure_s * freq_hz))
        measure = round(cycles / freq_hz * tick_hz)
        settle = round(settle_s * tick_hz)
        loop.run(settle)
        samples = measure // sample_ticks
        ticks = np.empty(samples)
        counts = np.empty(samples)
        for i in range(samples):
            loop.run(sample_ticks)
            tick = loop.next_tick - 1
            ticks[i] = tick
            counts[i] = joint.read_pot(tick)
    finally:
        hal.close()
    x = (counts - joint.pot_offset) / joint.pot_scale  # units of the full-force deflection
    amp, phase = fit_sine(ticks / tick_hz, x, freq_hz)
    static = amplitude * (1.0 + joint.flex_to_ext_area)
    return amp / static, phase


def pulse_schemes(cfg: Robot3Config, freqs_hz: Sequence[float] = DEFAULT_FREQS_HZ,
                  schemes: Sequence[str] = tuple(SCHEMES), amplitude: float = 0.3,
                  settle_s: float = 0.5, min_measure_s: float = 0.6) -> dict[str, Any]:
    """Figure 39 from the model: per scheme, normalised magnitude and phase (deg, unwrapped,
    lag negative) of the rig's position response to a sinusoidal force command."""
    if not 0.0 < amplitude <= 0.5:
        raise ValueError("amplitude must be in (0, 0.5]")
    phase: dict[str, list[float]] = {}
    magnitude: dict[str, list[float]] = {}
    curves: dict[str, list[float]] = {}
    for key in schemes:
        scfg = scheme_config(cfg, key)
        scheme, hz, pulse = SCHEMES[key]
        curve = scheme_valve_curve(cfg, scheme, hz, pulse)
        curves[key] = [round(f, 6) for _, f in curve]
        inverse = InverseCurve.from_curve(curve)
        mags, phases = [], []
        for f in freqs_hz:
            m, p = frequency_response(scfg, inverse, f, amplitude, settle_s, min_measure_s)
            mags.append(m)
            phases.append(p)
        unwrapped = np.unwrap(np.array(phases))
        unwrapped -= 2.0 * math.pi * round(unwrapped[0] / (2.0 * math.pi))  # first in (-pi, pi]
        phase[key] = [round(math.degrees(v), 3) for v in unwrapped]
        magnitude[key] = [round(m, 5) for m in mags]
    return {
        "freq_hz": [float(f) for f in freqs_hz],
        "phase_deg": phase,
        "magnitude": magnitude,
        "amplitude": amplitude,
        "valve_curves": curves,
        "schemes": {k: {"pulse_scheme": SCHEMES[k][0], "pwm_hz": SCHEMES[k][1],
                        "pfm_pulse_s": SCHEMES[k][2]} for k in schemes},
    }
