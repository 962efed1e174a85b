"""The seed's electromechanical valve model (section 6.2, Figure 36), for every simulated plant.

The model turns a commanded pulse train (CPT: the valve energized or not) into the actual
pulse train (APT: the valve open or not). Its state is an informal 'current' i in [0, 1]:

- Energized (CPT = 1): first-order charge toward 1, i(t) = 1 - (1 - i0) e^(-t/tau).
  The valve is open exactly while i >= threshold.
- De-energized (CPT = 0): linear discharge, i(t) = max(0, i0 - r t). A valve that was open
  when the CPT dropped stays open until i reaches 0; one that had not opened stays shut.
- Each phase starts from the current at the switching instant ("exchanging their state
  value at the time of CPT switching"). So if the CPT comes back on while the valve is still
  open but i < threshold, the valve is shut until the charge brings i back to threshold.

Derivation of the two rates from the config (`ValveModelConfig`):

    from cold, i reaches the threshold th after open_delay_cold_s (4 ms):
        1 - e^(-T_open/tau) = th  =>  tau = -T_open / ln(1 - th)
    from full, i reaches 0 after close_delay_full_s (1 ms):
        r = 1 / T_close

Numbers at 80 Hz PWM (period 12.5 ms), steady state, normalised to the period (computed
by this module; `tests/test_valve_model.py` checks them):

    threshold 0.70 (default): tau = 3.322 ms
        50 %: opens 0.320, closes 0.568 (the charge reaches only i = 0.848 in 6.25 ms, so
              the close delay is 0.85 ms, the seed's "slightly under 1 ms")
        <= 92 %: opens 0.320 (at 92 % the valve shuts 0.03 ms before the next period)
        93 %: 0.293   94 %: 0.251   95 %: 0.203   96 %: 0.143   97 %: 0.066
        >= 98 %: stays open (i never falls below 0.744 > 0.70 in the 0.25 ms off-time)
    threshold 0.75: tau = 2.885 ms, 50 % closes at 0.571, 93..97 % open at 0.293 .. 0.097,
        but 98 % does NOT quite stay open: the charge only reaches i = 0.9964 in 12.25 ms,
        so the 0.25 ms off-time leaves i = 0.7464 < 0.75 and the valve shuts for 41 us
        each period. In steady state 98 % stays open for th <= 0.746 and 97 % for
        th <= 0.600, so "open from 98 %, not from 97 %" needs th in about (0.600, 0.746].
        0.70 sits inside that window with margin on both sides, so it is the default.

The seed's 0.58 for the 50 % close is 0.5 + 1 ms, i.e. a close delay of exactly 1 ms; with
a linear discharge from i < 1 no threshold gives that while also keeping 98 % open, and the
seed's Figure 30 itself calls the close delay "slightly under 1 ms". The effect onset at
92 % comes out for any threshold: it is where the off-time (1 ms) equals the close delay.

Two implementations of the same model:
- `Valve`: analytic and event-driven. At each CPT edge it computes the current in closed
  form and the one APT change the new phase can hold (`change_time`), so a plant pays
  nothing between edges. Time is in whatever unit its `ValveParams` use (seconds, or
  ticks via `ValveParams.in_ticks`).
- `SteppedValve`: the block diagram stepped at a fixed dt: the reference the tests compare
  `Valve` against.

Tick quantisation (used by the rig plant, not by `Valve`): a plant that holds the APT
constant through each tick takes the APT of tick k to be the continuous APT at the tick's
midpoint (k + 1/2) dt; an APT change at time t therefore takes effect from tick
`effective_tick(t)` = ceil(t/dt - 1/2), i.e. rounded to the nearest tick boundary. The
nominal delays (4 ms = 32 ticks, 1 ms = 8 ticks at 8 kHz) sit on tick boundaries, far from
the rounding ties, so float noise cannot move them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from numba import njit

from config import numba_cache
from config.schema import ValveModelConfig

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

NEVER = math.inf  # `Valve.change_time` when the current phase holds no APT change


@njit(cache=True)
def switch_phase(t: float, energized: bool, edge_time: float, edge_current: float,
                 open_at_edge: bool, change_time: float, tau: float, rate: float,
                 threshold: float, log_shut: float, tie: float) -> tuple[float, bool, float]:
    """A CPT edge at time t (after `edge_time`) to `energized`, from the phase that began at
    `edge_time` with `edge_current` (the other CPT): the new phase's (current at t, APT at t,
    time of its one APT change or NEVER). Pure and compiled: `Valve.switch` and the robot
    plant's valve edges (`pneumatics.valve_edges`) both call it, so the model exists once."""
    dt = t - edge_time
    if energized:  # was discharging; the charge phase takes over, shut below threshold
        i = edge_current - dt * rate
        if i >= threshold:
            return i, True, NEVER
        if i < 0.0:
            i = 0.0
        return i, False, t + tau * (math.log(1.0 - i) - log_shut)
    # was charging; an open valve now stays open until the current is gone
    i = 1.0 - (1.0 - edge_current) * math.exp(-dt / tau)
    # A pulse exactly as long as the open delay is a tie in the model; it opens, whatever
    # the rounding of tau * ln(...) (hence the tolerance, ~1e-9 tau). 4 ulp(t), as math.ulp.
    ulp = math.nextafter(abs(t), math.inf) - abs(t)
    is_open = open_at_edge or t >= change_time - tie - 4.0 * ulp
    return i, is_open, (t + i / rate if is_open else NEVER)


# compile (or load numba's cache) at import, not at a plant's first valve edge inside a tick
switch_phase(1.0, True, 0.0, 0.0, False, NEVER, 1.0, 1.0, 0.5, math.log1p(-0.5), 1e-9)


def phase_current(t: float, energized: bool, edge_time: float, edge_current: float,
                  tau: float, rate: float) -> float:
    """The model's current at time t in the phase that began at `edge_time` (truth, tools)."""
    dt = t - edge_time
    if energized:
        return 1.0 - (1.0 - edge_current) * math.exp(-dt / tau)
    i = edge_current - dt * rate
    return i if i > 0.0 else 0.0


@dataclass(frozen=True)
class ValveParams:
    """The model's constants in one time unit (seconds unless made with `in_ticks`)."""

    tau: float  # charge time constant
    discharge_rate: float  # current lost per time unit while de-energized
    threshold: float  # current at which a charging valve opens

    @classmethod
    def from_config(cls, cfg: ValveModelConfig) -> ValveParams:
        """Derive tau and r from the two measured delays (see the module docstring)."""
        return cls(
            tau=-cfg.open_delay_cold_s / math.log1p(-cfg.threshold),
            discharge_rate=1.0 / cfg.close_delay_full_s,
            threshold=cfg.threshold,
        )

    def in_ticks(self, tick_hz: float) -> ValveParams:
        """The same model with time measured in ticks of `tick_hz` (for tick-driven plants)."""
        return ValveParams(self.tau * tick_hz, self.discharge_rate / tick_hz, self.threshold)

    def switch_constants(self) -> tuple[float, float, float, float, float]:
        """(tau, discharge rate, threshold, ln(1 - threshold), tie) for `switch_phase`: the
        charge time from i is tau (ln(1 - i) - ln(1 - threshold)); edges within the tie
        (1e-9 tau) of the open instant count as after it."""
        return (self.tau, self.discharge_rate, self.threshold, math.log1p(-self.threshold), 1e-9 * self.tau)

    def time_to_open(self, i0: float) -> float:
        """Charging time from i0 until the valve opens (0 if i0 is already at threshold)."""
        if i0 >= self.threshold:
            return 0.0
        return self.tau * math.log((1.0 - i0) / (1.0 - self.threshold))

    def time_to_empty(self, i0: float) -> float:
        """Discharging time from i0 until the current (and an open valve) reaches 0."""
        return i0 / self.discharge_rate


class Valve:
    """One valve, analytic and event-driven: the state is kept only at the last CPT edge.

    The APT at any time t after the last edge is `open_at_edge`, flipped once t reaches
    `change_time` (NEVER if the phase holds no change). Edges must come in time order.
    """

    __slots__ = (
        "_log_shut", "_rate", "_tau", "_threshold", "_tie", "change_time", "edge_current", "edge_time",
        "energized", "open_at_edge", "params",
    )

    def __init__(self, params: ValveParams, t: float = 0.0) -> None:
        self.params = params
        self._tau, self._rate, self._threshold, self._log_shut, self._tie = params.switch_constants()
        self.reset(t)

    def reset(self, t: float = 0.0) -> None:
        """Cold, de-energized and shut at time t."""
        self.edge_time = t
        self.edge_current = 0.0
        self.energized = False
        self.open_at_edge = False
        self.change_time = NEVER

    def current(self, t: float) -> float:
        """The model's current at time t (t at or after the last edge)."""
        return phase_current(t, self.energized, self.edge_time, self.edge_current, self._tau, self._rate)

    def is_open(self, t: float) -> bool:
        """The APT at time t (t at or after the last edge)."""
        return self.open_at_edge != (t >= self.change_time)

    def switch(self, t: float, energized: bool) -> None:
        """A CPT edge at time t. Setting the CPT it already has changes nothing."""
        if energized == self.energized:
            return
        if t < self.edge_time:
            raise ValueError(f"valve edge at {t} is before the previous edge at {self.edge_time}")
        # every argument of the one compiled signature (compiled at import, below)
        self.edge_current, self.open_at_edge, self.change_time = switch_phase(
            float(t), bool(energized), float(self.edge_time), float(self.edge_current),
            bool(self.open_at_edge), float(self.change_time), self._tau, self._rate, self._threshold,
            self._log_shut, self._tie)
        self.edge_time = t
        self.energized = energized


def effective_tick(t_ticks: float) -> int:
    """The first tick whose midpoint is at or after `t_ticks`: where a plant that holds the
    APT constant per tick applies an APT change that happens at `t_ticks`."""
    return math.ceil(t_ticks - 0.5)


def actual_pulse_train(
    params: ValveParams, edges: Iterable[tuple[float, bool]], until: float
) -> list[tuple[float, bool]]:
    """The APT of a cold, shut valve driven by the CPT `edges` ((time, energized), in time
    order), as its changes (time, open) up to and including `until`. A change and its undo
    at the same instant (a zero-length pulse) are both dropped."""
    valve = Valve(params)
    events: list[tuple[float, bool]] = []
    state = False

    def emit(t: float, is_open: bool) -> None:
        nonlocal state
        if is_open == state:
            return
        state = is_open
        if events and events[-1][0] == t:
            events.pop()
        else:
            events.append((t, is_open))

    for t, energized in edges:
        if t > until:
            break
        if valve.change_time <= t:
            emit(valve.change_time, not valve.open_at_edge)
        valve.switch(t, energized)
        emit(t, valve.is_open(t))
    if valve.change_time <= until:
        emit(valve.change_time, not valve.open_at_edge)
    return events


class SteppedValve:
    """Reference implementation: Figure 36 stepped at a fixed dt with the exact update of
    each phase over the step. Slow (one call per step); for tests and as a readable spec."""

    def __init__(self, params: ValveParams) -> None:
        self.params = params
        self.current = 0.0
        self.energized = False
        self.is_open = False

    def step(self, energized: bool, dt: float) -> None:
        """Hold the CPT at `energized` for dt; afterwards `current`/`is_open` are at the end.

        Each block is updated by its exact solution over the step: the charge block is the
        lag di/dt = (1 - i)/tau, the discharge block the ramp di/dt = -r stopped at 0."""
        p = self.params
        self.energized = energized
        if energized:
            self.current += (1.0 - self.current) * -math.expm1(-dt / p.tau)
            self.is_open = self.current >= p.threshold
        else:
            self.current = max(0.0, self.current - p.discharge_rate * dt)
            self.is_open = self.is_open and self.current > 0.0
