"""Pulse engines: turn the duty a joint's control law gives into the per-tick valve mask.

Each engine keeps the output mask of the next tick. Tick semantics are specified in
docs/TIMING.md; the tests check these engines against straightforward per-tick reference
models of that text. Everything here runs inside the tick: integers and preallocated lists
only, and work proportional to the valves that change, not to all 48.

Terms: N = ticks per PWM period; P = the tick at which a joint's period begins (its law
runs in tick P); d = the duty in whole percent (0..100); `on` = the energized ticks it asks
for, round(d*N/100) with halves rounded up.
"""

from __future__ import annotations

from abc import ABC, abstractmethod


class PulseEngine(ABC):
    """The common interface the scheduler drives, once per tick."""

    every_tick = False  # True: the control law runs every tick (continuous PWM)

    def __init__(self, ticks_per_period: int, valves: int) -> None:
        self.n = ticks_per_period
        self.valves = valves
        self.mask = 0  # the mask that will be written at the start of the next tick
        # on-ticks of each whole-percent duty, so the tick path does no arithmetic for it
        self.on_ticks = [(d * ticks_per_period + 50) // 100 for d in range(101)]

    def begin_tick(self, tick: int) -> None:  # noqa: B027 - optional hook, default no work
        """Called first in every tick, before any control law runs."""

    @abstractmethod
    def set_duty(self, tick: int, valve: int, duty: int) -> None:
        """The law run in `tick` asks `valve` for `duty` percent (an int 0..100)."""

    @abstractmethod
    def disable(self, tick: int, valve: int) -> None:
        """The valve's joint is disabled: de-energized from the next tick on, no pretension."""

    @abstractmethod
    def end_tick(self, tick: int) -> int:
        """Close the tick: return the mask to write at the start of tick + 1."""

    def clear(self) -> None:
        """Forget every pending pulse (e-stop); the mask becomes 0."""
        self.mask = 0


class WindowPWM(PulseEngine):
    """`simple` (lead 0) and `predicted` (lead = open delay D in ticks) PWM.

    A law run in tick P with `on` ticks energizes the valve over the output ticks
    [P+1-D, P+on-D] when on > D, and over [P+1-D, P] (de-energized at once) when on <= D;
    the energize edge of a period is set by the law of the period before it, which is the
    pretension. With D = 0 this is simple PWM: [P+1, P+on], nothing when on = 0.

    Stored as two rings of N slot bitmasks (energize edges, de-energize edges) applied as
    mask = (mask | on[s]) & ~off[s] each tick, so a tick costs a few integer operations.
    """

    def __init__(self, ticks_per_period: int, valves: int, lead: int) -> None:
        super().__init__(ticks_per_period, valves)
        if not 0 <= lead < ticks_per_period:
            raise ValueError(f"lead {lead} must be 0..{ticks_per_period - 1}")
        self.lead = lead
        self._on = [0] * ticks_per_period
        self._off = [0] * ticks_per_period
        self._off_slot = [-1] * valves

    def set_duty(self, tick: int, valve: int, duty: int) -> None:
        n = self.n
        on = self.on_ticks[duty]
        bit = 1 << valve
        lead = self.lead
        self._on[(tick + 1 - lead) % n] |= bit
        off, off_slot = self._off, self._off_slot
        old = off_slot[valve]
        if old >= 0:
            off[old] &= ~bit
        if on < n:
            excess = on - lead
            slot = (tick + 1 + (excess if excess > 0 else 0)) % n
            off[slot] |= bit
            off_slot[valve] = slot
        else:
            off_slot[valve] = -1

    def disable(self, tick: int, valve: int) -> None:
        n = self.n
        bit = 1 << valve
        self._on[(tick + 1 - self.lead) % n] &= ~bit
        old = self._off_slot[valve]
        if old >= 0:
            self._off[old] &= ~bit
        slot = (tick + 1) % n
        self._off[slot] |= bit
        self._off_slot[valve] = slot

    def end_tick(self, tick: int) -> int:
        slot = (tick + 1) % self.n
        self.mask = mask = (self.mask | self._on[slot]) & ~self._off[slot]
        return mask

    def clear(self) -> None:
        super().clear()
        for i in range(self.n):
            self._on[i] = 0
            self._off[i] = 0
        for v in range(self.valves):
            self._off_slot[v] = -1


class SawtoothPWM(PulseEngine):
    """`continuous` PWM: compare a per-joint sawtooth with the input sampled every tick.

    In tick k the valve is set for tick k+1 iff (k - P0) mod N < on_k, where P0 is the
    joint's period phase. For a constant input this equals simple PWM exactly.
    """

    every_tick = True

    def __init__(self, ticks_per_period: int, valves: int, valve_phase: list[int]) -> None:
        super().__init__(ticks_per_period, valves)
        self._phase = list(valve_phase)

    def set_duty(self, tick: int, valve: int, duty: int) -> None:
        bit = 1 << valve
        if (tick - self._phase[valve]) % self.n < self.on_ticks[duty]:
            self.mask |= bit
        else:
            self.mask &= ~bit

    def disable(self, tick: int, valve: int) -> None:
        self.mask &= ~(1 << valve)

    def end_tick(self, tick: int) -> int:
        return self.mask


class PulseFrequency(PulseEngine):
    """`pfm`: fixed pulses of W ticks at a rate set by the duty: rate = d/100 * (1/W pulse/tick).

    Integrate and fire in integers: every tick acc += d (the duty in force, percent); when
    acc >= 100*W the valve fires (energized for ticks k+1..k+W) and acc -= 100*W. At d = 100
    the pulses abut: the valve stays open. A law run in tick P sets the d in force from tick
    P+1. Fires are computed ahead as events, so a tick costs a dict look-up, not 48 updates.
    """

    def __init__(self, ticks_per_period: int, valves: int, pulse_ticks: int) -> None:
        super().__init__(ticks_per_period, valves)
        if pulse_ticks < 1:
            raise ValueError("pulse_ticks must be >= 1")
        self.width = pulse_ticks
        self.threshold = 100 * pulse_ticks
        self._acc = [0] * valves
        self._rate = [0] * valves
        self._at = [0] * valves  # the tick up to which _acc is accounted
        self._next_fire = [-1] * valves
        self._fire_at: dict[int, int] = {}
        self._pulse_end: dict[int, int] = {}  # tick whose end_tick de-energizes
        self._end_of = [-1] * valves

    def begin_tick(self, tick: int) -> None:
        ends = self._pulse_end.pop(tick, 0)
        if ends:
            self.mask &= ~ends
        fires = self._fire_at.pop(tick, 0)
        while fires:
            low = fires & -fires
            fires ^= low
            valve = low.bit_length() - 1
            self._acc[valve] += self._rate[valve] * (tick - self._at[valve]) - self.threshold
            self._at[valve] = tick
            self.mask |= low
            self._end_pulse_at(valve, tick + self.width)
            self._schedule(valve, tick)

    def set_duty(self, tick: int, valve: int, duty: int) -> None:
        self._set_rate(tick, valve, duty)

    def disable(self, tick: int, valve: int) -> None:
        self._set_rate(tick, valve, 0)
        self.mask &= ~(1 << valve)
        end = self._end_of[valve]
        if end >= 0:
            self._drop(self._pulse_end, end, 1 << valve)
            self._end_of[valve] = -1

    def end_tick(self, tick: int) -> int:
        return self.mask

    def clear(self) -> None:
        super().clear()
        self._fire_at.clear()
        self._pulse_end.clear()
        for v in range(self.valves):
            self._acc[v] = 0
            self._rate[v] = 0
            self._next_fire[v] = -1
            self._end_of[v] = -1

    def _set_rate(self, tick: int, valve: int, percent: int) -> None:
        self._acc[valve] += self._rate[valve] * (tick - self._at[valve])
        self._at[valve] = tick
        pending = self._next_fire[valve]
        if pending >= 0:
            self._drop(self._fire_at, pending, 1 << valve)
            self._next_fire[valve] = -1
        self._rate[valve] = percent
        self._schedule(valve, tick)

    def _schedule(self, valve: int, tick: int) -> None:
        rate = self._rate[valve]
        if rate <= 0:
            self._next_fire[valve] = -1
            return
        need = self.threshold - self._acc[valve]
        wait = -(-need // rate) if need > 0 else 1
        fire = tick + wait
        self._fire_at[fire] = self._fire_at.get(fire, 0) | (1 << valve)
        self._next_fire[valve] = fire

    def _end_pulse_at(self, valve: int, end: int) -> None:
        # `end` is the pulse's last energized tick: begin_tick(end) drops the bit, so the
        # mask written at end+1 has it off, unless a pulse fired in that same begin_tick
        old = self._end_of[valve]
        if old >= 0:
            self._drop(self._pulse_end, old, 1 << valve)
        self._pulse_end[end] = self._pulse_end.get(end, 0) | (1 << valve)
        self._end_of[valve] = end

    @staticmethod
    def _drop(events: dict[int, int], tick: int, bit: int) -> None:
        left = events.get(tick, 0) & ~bit
        if left:
            events[tick] = left
        else:
            events.pop(tick, None)
