"""The seed's Figure 37 test bench, one per joint: two antagonistic simplified air cylinders,
fed through the valve model, moving a lightly damped mass on a spring.

Per joint (areas from the joint's `CylinderConfig`):

- Valves: the joint's extensor and flexor valves, each a `valve.Valve` (Figure 36).
- Chambers (Figure 38): the gauge pressure of a chamber whose valve is actually open
  follows inflate_rate/(s + inflate_rate) toward supply, of a shut one
  exhaust_rate/(s + exhaust_rate) toward 0. Exact exponentials always stay in [0, supply].
- Mass: m x'' + c x' + k x = F, F = p_ext A_ext - p_flex A_flex.
  * stiffness: full supply on the extensor alone holds the mass statically at
    `full_force_deflection` of the half-travel: k = supply A_ext / (d travel/2). With the
    default d = 0.5 a one-sided full force puts the pot at 3/4 of its range, and the
    overshoot of the lightly damped mass (37 % for a step at zeta = 0.3; less here,
    because the chamber fills gradually) still stays on scale.
  * mass: chosen so that the -3 dB cutoff of X/F relative to its DC gain is `cutoff_hz`
    (the seed's 10 Hz). For H(s) = wn^2/(s^2 + 2 zeta wn s + wn^2), |H(j w)|^2 = 1/2 at
    (w/wn)^2 = a + sqrt(a^2 + 1), a = 1 - 2 zeta^2; so wn = wc / sqrt(a + sqrt(a^2 + 1))
    (6.88 Hz for 10 Hz and zeta = 0.3: the cutoff lies above the resonant peak), and
    m = k / wn^2, c = 2 zeta sqrt(k m). E.g. a 3/4-inch bore at 100 psig: 196 N,
    k = 15.7 kN/m, m = 8.4 kg.
- Sensors, 12-bit counts: the joint's pot reads the mass position, mid-scale at 0, -travel/2
  .. +travel/2 over 0 .. 4095, clipped. A leg's three strain channels (IPF, IPT, OPT) read
  a load cell in the rod of the leg's first, second and third joint, i.e. that joint's net
  cylinder force, mid-scale at 0 and +-supply A_ext full scale. Optional Gaussian noise
  (`noise_counts`, seeded): the same config and inputs give bit-identical counts.

Why it is fast: nothing is done per tick. State is normalised (chamber pressure as a
fraction of supply, position as a fraction of the static full-force deflection), so the
per-joint system is the linear 4-state (p_ext, p_flex, x, v) with one of four valve
combinations, and its exact transition over n ticks is a table look-up (`TABLE_TICKS`
entries per combination, shared by joints with the same rod/bore ratio). A joint is
advanced only when one of its channels is read or one of its valves is switched, jumping
from one APT change to the next. APT changes are tick-quantised (`valve.effective_tick`):
the APT is held over each tick at its value at the tick's midpoint. The valve currents and
their change times themselves are exact.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from config.schema import BenchConfig, JointConfig, Robot3Config
from sim_backend.valve import NEVER, Valve, ValveParams, effective_tick

TABLE_TICKS = 256  # longest jump taken from the table; longer ones are chained
NEVER_TICK = 1 << 62  # no pending APT change

# Coefficients of one n-tick transition under one valve combination:
# (e_ext, target_ext, e_flex, target_flex, x row (5), v row (5)); the rows act on
# (p_ext, p_flex, x, v, 1) and the pressures go p <- target + (p - target) e.
Row = tuple[float, float, float, float, float, float, float, float, float, float, float, float, float, float]
Tables = tuple[list[Row], list[Row], list[Row], list[Row]]  # by combo = 2 * ext_open + flex_open

Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MassSpring:
    """The bench's damped mass, in SI units."""

    mass_kg: float
    stiffness_n_per_m: float
    damping_n_s_per_m: float

    @classmethod
    def design(cls, cutoff_hz: float, damping_ratio: float, stiffness_n_per_m: float) -> MassSpring:
        """The mass and damper that give X/F a -3 dB cutoff of `cutoff_hz` at this stiffness."""
        wn = 2.0 * math.pi * natural_frequency_hz(cutoff_hz, damping_ratio)
        mass = stiffness_n_per_m / (wn * wn)
        return cls(mass, stiffness_n_per_m, 2.0 * damping_ratio * math.sqrt(stiffness_n_per_m * mass))

    @property
    def natural_hz(self) -> float:
        return math.sqrt(self.stiffness_n_per_m / self.mass_kg) / (2.0 * math.pi)

    @property
    def damping_ratio(self) -> float:
        return self.damping_n_s_per_m / (2.0 * math.sqrt(self.stiffness_n_per_m * self.mass_kg))


def natural_frequency_hz(cutoff_hz: float, damping_ratio: float) -> float:
    """The natural frequency of a second-order low-pass whose -3 dB point is `cutoff_hz`."""
    a = 1.0 - 2.0 * damping_ratio * damping_ratio
    return cutoff_hz / math.sqrt(a + math.sqrt(a * a + 1.0))


@dataclass(frozen=True)
class JointTruth:
    """What a joint's bench is doing at one tick (for tests and tools, not the tick path)."""

    name: str
    tick: int
    position_m: float
    velocity_m_s: float
    p_ext_pa: float
    p_flex_pa: float
    force_n: float
    ext_energized: bool
    flex_energized: bool
    ext_open: bool  # the APT held over this tick
    flex_open: bool
    ext_current: float  # the valve model's 'current' at the tick
    flex_current: float


def expm(a: Matrix) -> Matrix:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices only)."""
    norm = float(np.abs(a).sum(axis=1).max())
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    x = a / float(2**squarings)
    term = np.eye(a.shape[0])
    result = term.copy()
    for k in range(1, 18):
        term = term @ x / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def transition_tables(
    bench: BenchConfig, flex_to_ext_area: float, tick_hz: int, ticks: int = TABLE_TICKS
) -> Tables:
    """Exact n-tick transitions, n = 0..ticks, of the normalised joint system for each valve
    combination (index 2 * ext_open + flex_open)."""
    h = 1.0 / tick_hz
    wn = 2.0 * math.pi * natural_frequency_hz(bench.cutoff_hz, bench.damping_ratio)
    tables: list[list[Row]] = []
    for combo in range(4):
        ext_open, flex_open = bool(combo & 2), bool(combo & 1)
        a_ext = bench.inflate_rate if ext_open else bench.exhaust_rate
        a_flex = bench.inflate_rate if flex_open else bench.exhaust_rate
        t_ext, t_flex = float(ext_open), float(flex_open)
        a = np.zeros((5, 5))
        a[0, 0], a[0, 4] = -a_ext, a_ext * t_ext
        a[1, 1], a[1, 4] = -a_flex, a_flex * t_flex
        a[2, 3] = 1.0
        a[3, :4] = (wn * wn, -flex_to_ext_area * wn * wn, -wn * wn, -2.0 * bench.damping_ratio * wn)
        step = expm(a * h)
        phi = np.eye(5)
        rows: list[Row] = []
        for n in range(ticks + 1):
            x, v = phi[2], phi[3]
            rows.append((
                math.exp(-a_ext * h * n), t_ext, math.exp(-a_flex * h * n), t_flex,
                float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]),
                float(v[0]), float(v[1]), float(v[2]), float(v[3]), float(v[4]),
            ))
            phi = step @ phi
        tables.append(rows)
    return tables[0], tables[1], tables[2], tables[3]


class Adc:
    """Float reading -> clipped integer counts, with the bench's optional seeded noise."""

    def __init__(self, bits: int, noise_counts: float, seed: int) -> None:
        self.max_count = (1 << bits) - 1
        self.half_span = self.max_count / 2.0  # counts from mid-scale to either end
        self.noise = noise_counts
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self._gauss = random.Random(self.seed).gauss

    def counts(self, value: float) -> int:
        """`value` in counts (mid-scale already added), noised, rounded, clipped."""
        if self.noise:
            value += self._gauss(0.0, self.noise)
        c = int(value + 0.5)
        if c > self.max_count:
            return self.max_count
        return c if c > 0 else 0

    def mid_scale(self, tick: int) -> int:
        """The reading of a channel nothing is wired to."""
        return self.counts(self.half_span)


class JointBench:
    """One joint's bench. Times are integer ticks; state is kept at tick `t` only."""

    __slots__ = (
        "_tables", "adc", "combo", "config", "flex_valve", "ext_valve", "full_deflection_m",
        "flex_to_ext_area", "full_force_n", "mass", "pend_ext", "pend_flex", "pot_scale",
        "p_ext", "p_flex", "strain_scale", "supply_pa", "t", "v", "x",
    )

    def __init__(self, joint: JointConfig, bench: BenchConfig, valve: ValveParams,
                 tables: Tables, adc: Adc) -> None:
        self.config = joint
        self.supply_pa = bench.supply_pa
        self.flex_to_ext_area = joint.cylinder.flexor_area_m2 / joint.cylinder.extensor_area_m2
        self.full_force_n = bench.supply_pa * joint.cylinder.extensor_area_m2
        self.full_deflection_m = bench.full_force_deflection * bench.travel_m / 2.0
        self.mass = MassSpring.design(
            bench.cutoff_hz, bench.damping_ratio, self.full_force_n / self.full_deflection_m
        )
        self.adc = adc
        self.pot_scale = adc.half_span * bench.full_force_deflection  # counts per unit x
        self.strain_scale = adc.half_span  # counts per unit force (full_force_n)
        self._tables = tables
        self.ext_valve = Valve(valve)
        self.flex_valve = Valve(valve)
        self.reset()

    def reset(self) -> None:
        """At rest at tick 0: chambers vented, valves cold and shut."""
        self.t = 0
        self.p_ext = self.p_flex = self.x = self.v = 0.0  # normalised, see `truth`
        self.combo = 0
        self.pend_ext = self.pend_flex = NEVER_TICK
        self.ext_valve.reset()
        self.flex_valve.reset()

    # ---- the tick path ------------------------------------------------------------------
    def advance(self, tick: int) -> None:
        """Bring the state to `tick`, applying the APT changes due on the way."""
        t = self.t
        if tick <= t:
            if tick < t:
                raise ValueError(f"joint {self.config.name}: tick {tick} is before tick {t}")
            return
        while True:
            if self.pend_ext <= self.pend_flex:
                due, bit = self.pend_ext, 2
            else:
                due, bit = self.pend_flex, 1
            if due > tick:
                break
            if due > t:
                self._run(due - t)
                t = due
            self.combo ^= bit
            if bit == 2:
                self.pend_ext = NEVER_TICK
            else:
                self.pend_flex = NEVER_TICK
        if tick > t:
            self._run(tick - t)
        self.t = tick

    def _run(self, n: int) -> None:
        """n ticks under the current valve combination (exact)."""
        rows = self._tables[self.combo]
        pe, pf, x, v = self.p_ext, self.p_flex, self.x, self.v
        while n > 0:
            jump = n if n < TABLE_TICKS else TABLE_TICKS
            n -= jump
            ee, te, ef, tf, a0, a1, a2, a3, a4, b0, b1, b2, b3, b4 = rows[jump]
            x, v = a0 * pe + a1 * pf + a2 * x + a3 * v + a4, b0 * pe + b1 * pf + b2 * x + b3 * v + b4
            pe = te + (pe - te) * ee
            pf = tf + (pf - tf) * ef
        self.p_ext, self.p_flex, self.x, self.v = pe, pf, x, v

    def switch(self, tick: int, flexor: bool, energized: bool) -> None:
        """A CPT edge of one of this joint's valves at the start of `tick`."""
        self.advance(tick)
        valve = self.flex_valve if flexor else self.ext_valve
        valve.switch(tick, energized)
        is_open = valve.open_at_edge
        due = NEVER_TICK
        if valve.change_time != NEVER:
            due = effective_tick(valve.change_time)
            if due <= tick:
                is_open = not is_open
                due = NEVER_TICK
        bit = 1 if flexor else 2
        self.combo = self.combo | bit if is_open else self.combo & ~bit
        if flexor:
            self.pend_flex = due
        else:
            self.pend_ext = due

    def read_pot(self, tick: int) -> int:
        self.advance(tick)
        adc = self.adc
        return adc.counts(adc.half_span + self.pot_scale * self.x)

    def read_strain(self, tick: int) -> int:
        self.advance(tick)
        adc = self.adc
        return adc.counts(adc.half_span + self.strain_scale * (self.p_ext - self.flex_to_ext_area * self.p_flex))

    # ---- not the tick path ----------------------------------------------------------------
    def truth(self, tick: int) -> JointTruth:
        """Advance to `tick` and report in SI units."""
        self.advance(tick)
        ps = self.supply_pa
        return JointTruth(
            name=self.config.name,
            tick=tick,
            position_m=self.x * self.full_deflection_m,
            velocity_m_s=self.v * self.full_deflection_m,
            p_ext_pa=self.p_ext * ps,
            p_flex_pa=self.p_flex * ps,
            force_n=(self.p_ext - self.flex_to_ext_area * self.p_flex) * self.full_force_n,
            ext_energized=self.ext_valve.energized,
            flex_energized=self.flex_valve.energized,
            ext_open=bool(self.combo & 2),
            flex_open=bool(self.combo & 1),
            ext_current=self.ext_valve.current(tick),
            flex_current=self.flex_valve.current(tick),
        )


class BenchPlant:
    """Every joint's bench, the valve-number and channel-number maps onto them."""

    def __init__(self, cfg: Robot3Config) -> None:
        bench = cfg.bench
        self.tick_hz = cfg.llc.tick_hz
        self.valve_params = ValveParams.from_config(cfg.valve_model).in_ticks(self.tick_hz)
        self.adc = Adc(cfg.robot.adc.bits, bench.noise_counts, bench.seed)
        shared: dict[float, Tables] = {}  # joints with the same area ratio share one table
        joints: list[JointBench] = []
        for jc in cfg.robot.joints:
            ratio = jc.cylinder.flexor_area_m2 / jc.cylinder.extensor_area_m2
            if ratio not in shared:
                shared[ratio] = transition_tables(bench, ratio, self.tick_hz)
            joints.append(JointBench(jc, bench, self.valve_params, shared[ratio], self.adc))
        self.joints = tuple(joints)

        self._valve_sides: list[tuple[JointBench, bool] | None] = [None] * cfg.robot.valves
        readers: list[Callable[[int], int]] = [self.adc.mid_scale] * cfg.robot.adc.channels
        for joint in self.joints:
            self._valve_sides[joint.config.extensor_valve] = (joint, False)
            self._valve_sides[joint.config.flexor_valve] = (joint, True)
            readers[joint.config.pot_channel] = joint.read_pot
        for leg in cfg.robot.legs:
            on_leg = [j for j in self.joints if j.config.leg == leg.name]
            for channel, joint in zip(leg.strain_channels, on_leg, strict=False):
                readers[channel] = joint.read_strain
        self._readers = readers

    def reset(self) -> None:
        self.adc.reset()
        for joint in self.joints:
            joint.reset()

    def switch_valves(self, tick: int, changed: int, mask: int) -> None:
        """CPT edges at the start of `tick` of the valves whose bits are set in `changed`."""
        sides = self._valve_sides
        while changed:
            low = changed & -changed
            changed ^= low
            target = sides[low.bit_length() - 1]
            if target is not None:
                target[0].switch(tick, target[1], mask & low != 0)

    @property
    def readers(self) -> list[Callable[[int], int]]:
        """Per channel: the function giving its counts at a tick (the HAL's read path)."""
        return self._readers

    def read(self, tick: int, channel: int) -> int:
        return self._readers[channel](tick)

    def truth(self, tick: int) -> tuple[JointTruth, ...]:
        """Every joint at `tick` (no later than the next tick the plant will be driven at)."""
        return tuple(joint.truth(tick) for joint in self.joints)
