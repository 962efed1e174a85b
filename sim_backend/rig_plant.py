"""The seed's Figure 37 test rig, one per joint: two antagonistic simplified air cylinders,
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

Why it is fast: nothing is done per tick. The state is normalised (chamber pressure as a
fraction of supply, position as a fraction of the static full-force deflection) and the
mass is kept in its modal coordinate, one complex number xi with x = Re(xi) (possible as
the mass is under-damped, damping_ratio < 1). Under each of the four valve combinations
the system is linear, and its exact transition over n ticks is a table row:

    xi <- L xi + g_ext p_ext + g_flex p_flex + g_0      (complex coefficients)
    p  <- target + (p - target) e                       (each chamber; stays in [0, 1])

(`Transitions`; `TABLE_TICKS` rows per combination, shared by joints with the same
flexor/extensor area ratio). A CPT edge only reschedules the valve's APT changes; a joint
is advanced when one of its channels is read, jumping from one APT change to the next.
APT changes are tick-quantised (`valve.effective_tick`): the APT is held over each tick at
its value at the tick's midpoint. The valve currents and change times themselves are exact.
"""

from __future__ import annotations

import math
import random
from bisect import insort
from collections.abc import Callable
from dataclasses import dataclass
from math import ceil as _ceil

import numpy as np
import numpy.typing as npt

from config.schema import JointConfig, RigConfig, Robot3Config
from sim_backend.valve import NEVER, Valve, ValveParams

TABLE_TICKS = 256  # longest jump taken from the table; longer ones are chained
NEVER_TICK = 1 << 60  # no pending APT change
_END = NEVER_TICK << 2  # ends every joint's schedule of APT changes
_MAX_SCHEDULED = 64  # a joint nobody reads is advanced when its schedule gets this long

# One n-tick transition under one valve combination (see the module docstring):
# (e_ext, target_ext, e_flex, target_flex, L, g_ext, g_flex, g_0).
Row = tuple[float, float, float, float, complex, complex, complex, complex]
Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MassSpring:
    """The rig's damped mass, in SI units."""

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
    """What a joint's rig is doing at one tick (for tests and tools, not the tick path)."""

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


@dataclass(frozen=True)
class Transitions:
    """Exact n-tick transitions (n = 0..ticks) of the normalised joint system, per valve
    combination (index 2 * ext_open + flex_open), and the modal coordinate's definition."""

    rows: tuple[list[Row], list[Row], list[Row], list[Row]]
    to_modal: tuple[complex, complex]  # xi = w . (x, v)
    velocity: complex  # v = 2 Re(velocity * xi); x = Re(xi)

    @classmethod
    def build(cls, rig: RigConfig, flex_to_ext_area: float, tick_hz: int,
              ticks: int = TABLE_TICKS) -> Transitions:
        h = 1.0 / tick_hz
        wn = 2.0 * math.pi * natural_frequency_hz(rig.cutoff_hz, rig.damping_ratio)
        mass = np.array([[0.0, 1.0], [-wn * wn, -2.0 * rig.damping_ratio * wn]])
        eigenvalues, vectors = np.linalg.eig(mass)
        k = int(np.argmax(eigenvalues.imag))  # the pair is complex as damping_ratio < 1
        right = vectors[:, k] * (0.5 / vectors[0, k])  # so that x = r_x xi + conj = Re(xi)
        basis = np.column_stack([right, right.conj()])
        w = np.linalg.inv(basis)[0]  # xi = w . (x, v)
        rows: list[list[Row]] = []
        for combo in range(4):
            ext_open, flex_open = bool(combo & 2), bool(combo & 1)
            a_ext = rig.inflate_rate if ext_open else rig.exhaust_rate
            a_flex = rig.inflate_rate if flex_open else rig.exhaust_rate
            t_ext, t_flex = float(ext_open), float(flex_open)
            a = np.zeros((5, 5))  # on (p_ext, p_flex, x, v, 1)
            a[0, 0], a[0, 4] = -a_ext, a_ext * t_ext
            a[1, 1], a[1, 4] = -a_flex, a_flex * t_flex
            a[2:4, 2:4] = mass
            a[3, 0], a[3, 1] = wn * wn, -flex_to_ext_area * wn * wn
            step = expm(a * h)
            phi = np.eye(5)
            table: list[Row] = []
            for n in range(ticks + 1):
                xi_row = w @ phi[2:4]  # xi after n ticks, as a function of the state before
                table.append((
                    math.exp(-a_ext * h * n), t_ext, math.exp(-a_flex * h * n), t_flex,
                    complex(xi_row[2:4] @ right), complex(xi_row[0]), complex(xi_row[1]),
                    complex(xi_row[4]),
                ))
                phi = step @ phi
            rows.append(table)
        return cls(
            rows=(rows[0], rows[1], rows[2], rows[3]),
            to_modal=(complex(w[0]), complex(w[1])),
            velocity=complex(right[1]),
        )


class Adc:
    """Float reading -> clipped integer counts, with the rig's optional seeded noise."""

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


class RigValve(Valve):
    """A valve of a joint's rig: the valve model plus its share of the joint's schedule of
    tick-quantised APT changes (`JointRig.changes`)."""

    __slots__ = ("bit", "changes", "joint", "pending")

    def __init__(self, params: ValveParams, joint: JointRig, bit: int) -> None:
        super().__init__(params)
        self.joint = joint
        self.bit = bit  # this valve's bit in the joint's valve combination
        self.changes = joint.changes  # the same list object for the joint's whole life
        self.pending = -1  # this valve's last scheduled change (-1: none)

    def reset(self, t: float = 0.0) -> None:
        super().reset(t)
        self.pending = -1

    def edge(self, tick: int, energized: bool) -> None:
        """A CPT edge at the start of `tick`: reschedule this valve's APT changes.

        The APT of tick m is the model's APT at m + 1/2 (`valve.effective_tick`). The
        joint's state is not touched; it is advanced by reads, or here when its schedule
        grows long."""
        if energized == self.energized:
            return
        joint = self.joint
        if tick < joint.t:
            raise ValueError(f"joint {joint.config.name}: edge at tick {tick} is before tick {joint.t}")
        half = tick + 0.5
        was_open = self.open_at_edge != (half >= self.change_time)  # is_open(half), inline
        self.switch(tick, energized)
        changes = self.changes
        if self.pending > (tick << 2 | 3):  # the old phase's change, after this tick: void
            changes.remove(self.pending)
        self.pending = -1
        is_open = self.open_at_edge
        change = self.change_time
        if change <= half:  # the new phase changes the APT within this tick's first half
            is_open = not is_open
        elif change != NEVER:
            self.pending = _ceil(change - 0.5) << 2 | self.bit  # effective_tick, inline
            insort(changes, self.pending)
        if is_open != was_open:
            insort(changes, tick << 2 | self.bit)
        if len(changes) > _MAX_SCHEDULED:
            joint.advance(tick)


class JointRig:
    """One joint's rig. Times are integer ticks; the state is kept at tick `t` only."""

    __slots__ = (
        "_counts", "_rows", "changes", "combo", "config", "ext_valve", "flex_to_ext_area",
        "flex_valve", "full_deflection_m", "full_force_n", "mass", "p_ext", "p_flex",
        "pot_offset", "pot_scale", "strain_scale", "supply_pa", "t", "transitions", "xi",
    )

    def __init__(self, joint: JointConfig, rig: RigConfig, valve: ValveParams,
                 transitions: Transitions, adc: Adc) -> None:
        self.config = joint
        self.supply_pa = rig.supply_pa
        self.flex_to_ext_area = joint.cylinder.flexor_area_m2 / joint.cylinder.extensor_area_m2
        self.full_force_n = rig.supply_pa * joint.cylinder.extensor_area_m2
        self.full_deflection_m = rig.full_force_deflection * rig.travel_m / 2.0
        self.mass = MassSpring.design(
            rig.cutoff_hz, rig.damping_ratio, self.full_force_n / self.full_deflection_m
        )
        self.transitions = transitions
        self._rows = transitions.rows
        self._counts = adc.counts
        self.pot_offset = adc.half_span
        self.pot_scale = adc.half_span * rig.full_force_deflection  # counts per unit x
        self.strain_scale = adc.half_span  # counts per unit force (full_force_n)
        self.changes: list[int] = []
        self.ext_valve = RigValve(valve, self, 2)
        self.flex_valve = RigValve(valve, self, 1)
        self.reset()

    def reset(self) -> None:
        """At rest at tick 0: chambers vented, valves cold and shut."""
        self.t = 0
        self.p_ext = self.p_flex = 0.0  # fractions of supply
        self.xi = 0j  # modal coordinate of the mass; Re(xi) = x / full deflection
        self.combo = 0  # APT of both valves over tick t: 2 * ext_open + flex_open
        self.changes[:] = [_END]  # scheduled APT changes, `tick << 2 | valve bit`, sorted
        self.ext_valve.reset()
        self.flex_valve.reset()

    # ---- the tick path ------------------------------------------------------------------
    def advance(self, tick: int) -> None:
        """Bring the state to `tick`: exact jumps from one scheduled APT change to the next."""
        while tick - self.t > TABLE_TICKS:  # rare: keep every jump within the table
            self.advance(self.t + TABLE_TICKS)
        t = self.t
        if tick <= t:
            if tick < t:
                raise ValueError(f"joint {self.config.name}: tick {tick} is before tick {t}")
            return
        pe, pf, xi = self.p_ext, self.p_flex, self.xi
        combo, rows, changes = self.combo, self._rows, self.changes
        i = 0
        while True:
            change = changes[i]  # the list ends with _END, so this always exists
            due = change >> 2
            stop = due if due < tick else tick
            if stop > t:
                ee, te, ef, tf, lam, g_ext, g_flex, g_0 = rows[combo][stop - t]
                xi = lam * xi + g_ext * pe + g_flex * pf + g_0
                pe = te + (pe - te) * ee
                pf = tf + (pf - tf) * ef
                t = stop
            if due > tick:
                break
            combo ^= change & 3
            i += 1
        if i:
            del changes[:i]
        self.p_ext, self.p_flex, self.xi, self.combo, self.t = pe, pf, xi, combo, tick

    def read_pot(self, tick: int) -> int:
        self.advance(tick)
        return self._counts(self.pot_offset + self.pot_scale * self.xi.real)

    def read_strain(self, tick: int) -> int:
        self.advance(tick)
        force = self.p_ext - self.flex_to_ext_area * self.p_flex  # / full_force_n
        return self._counts(self.pot_offset + self.strain_scale * force)

    # ---- not the tick path ----------------------------------------------------------------
    def truth(self, tick: int) -> JointTruth:
        """Advance to `tick` and report in SI units."""
        self.advance(tick)
        ps = self.supply_pa
        return JointTruth(
            name=self.config.name,
            tick=tick,
            position_m=self.xi.real * self.full_deflection_m,
            velocity_m_s=2.0 * (self.transitions.velocity * self.xi).real * self.full_deflection_m,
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


def _unwired(tick: int, energized: bool) -> None:
    """The edge handler of a valve no joint uses."""


class RigPlant:
    """Every joint's rig, and the valve-number and channel-number maps onto them."""

    def __init__(self, cfg: Robot3Config) -> None:
        rig = cfg.rig
        self.tick_hz = cfg.llc.tick_hz
        self.valve_params = ValveParams.from_config(cfg.valve_model).in_ticks(self.tick_hz)
        self.adc = Adc(cfg.robot.adc.bits, rig.noise_counts, rig.seed)
        shared: dict[float, Transitions] = {}  # joints with the same area ratio share one
        joints: list[JointRig] = []
        for jc in cfg.robot.joints:
            ratio = jc.cylinder.flexor_area_m2 / jc.cylinder.extensor_area_m2
            if ratio not in shared:
                shared[ratio] = Transitions.build(rig, ratio, self.tick_hz)
            joints.append(JointRig(jc, rig, self.valve_params, shared[ratio], self.adc))
        self.joints = tuple(joints)

        edges: list[Callable[[int, bool], None]] = [_unwired] * cfg.robot.valves
        readers: list[Callable[[int], int]] = [self.adc.mid_scale] * cfg.robot.adc.channels
        for joint in self.joints:
            edges[joint.config.extensor_valve] = joint.ext_valve.edge
            edges[joint.config.flexor_valve] = joint.flex_valve.edge
            readers[joint.config.pot_channel] = joint.read_pot
        for leg in cfg.robot.legs:
            on_leg = [j for j in self.joints if j.config.leg == leg.name]
            for channel, joint in zip(leg.strain_channels, on_leg, strict=False):
                readers[channel] = joint.read_strain
        self._edges = edges
        self._readers = readers

    @property
    def now(self) -> int:
        """The latest tick any joint has been advanced to."""
        return max(joint.t for joint in self.joints)

    def reset(self) -> None:
        self.adc.reset()
        for joint in self.joints:
            joint.reset()

    def switch_valves(self, tick: int, changed: int, mask: int) -> None:
        """CPT edges at the start of `tick` of the valves whose bits are set in `changed`."""
        edges = self._edges
        while changed:
            low = changed & -changed
            changed ^= low
            edges[low.bit_length() - 1](tick, mask & low != 0)

    @property
    def readers(self) -> list[Callable[[int], int]]:
        """Per channel: the function giving its counts at a tick (the HAL's read path)."""
        return self._readers

    def read(self, tick: int, channel: int) -> int:
        return self._readers[channel](tick)

    def truth(self, tick: int) -> tuple[JointTruth, ...]:
        """Every joint at `tick` (no later than the next tick the plant will be driven at)."""
        return tuple(joint.truth(tick) for joint in self.joints)
