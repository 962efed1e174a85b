"""Typed, frozen config objects: the robot description and every tunable of the stack.

Units are SI (m, rad, Pa gauge, s). Each class checks its own ranges in `__post_init__`;
`Robot3Config` checks what spans sections (the valve map, the channel map, tick/PWM rates).
A `ValueError` raised here is reported by the loader with the file and the dotted key.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

PulseScheme = Literal["simple", "predicted", "continuous", "pfm"]
PULSE_SCHEMES: tuple[str, ...] = ("simple", "predicted", "continuous", "pfm")


def _require(ok: bool, reason: str) -> None:
    if not ok:
        raise ValueError(reason)


def _is_index(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class AdcConfig:
    channels: int = 42
    bits: int = 12
    # how far each pot's electrical travel reaches beyond its joint's mechanical range, at
    # each end (rad): with 0 a joint resting on a stop reads the rail, which the LLC cannot
    # tell from a broken lead or a saturated channel
    pot_margin_rad: float = 0.05

    def __post_init__(self) -> None:
        _require(1 <= self.channels <= 64, f"adc.channels must be 1..64, got {self.channels}")
        _require(8 <= self.bits <= 24, f"adc.bits must be 8..24, got {self.bits}")
        _require(math.isfinite(self.pot_margin_rad) and 0.0 <= self.pot_margin_rad <= 0.5,
                 f"adc.pot_margin_rad must be 0..0.5 rad, got {self.pot_margin_rad}")

    @property
    def max_count(self) -> int:
        return (1 << self.bits) - 1


@dataclass(frozen=True)
class CylinderConfig:
    """A double-acting cylinder; `count` identical ones in parallel act on the joint."""

    bore_m: float
    rod_m: float
    stroke_m: float
    count: int = 1

    def __post_init__(self) -> None:
        _require(0.003 <= self.bore_m <= 0.2, f"bore_m {self.bore_m} is not 3 mm..200 mm")
        _require(0.0 <= self.rod_m < self.bore_m, "rod_m must be >= 0 and below bore_m")
        _require(0.002 <= self.stroke_m <= 0.5, f"stroke_m {self.stroke_m} is not 2 mm..0.5 m")
        _require(1 <= self.count <= 4, f"count must be 1..4, got {self.count}")

    @property
    def extensor_area_m2(self) -> float:
        """Cap-side piston area (pressure here extends the cylinder)."""
        return self.count * math.pi * self.bore_m**2 / 4.0

    @property
    def flexor_area_m2(self) -> float:
        """Rod-side annulus area (pressure here retracts the cylinder)."""
        return self.count * math.pi * (self.bore_m**2 - self.rod_m**2) / 4.0


@dataclass(frozen=True)
class LegConfig:
    name: str
    strain_channels: tuple[int, int, int]  # IPF, IPT, OPT (seed Figure 2)


@dataclass(frozen=True)
class JointConfig:
    name: str
    leg: str
    pot_channel: int
    extensor_valve: int
    flexor_valve: int
    min_rad: float
    max_rad: float
    cylinder: CylinderConfig
    uses_leg_strain: bool = True  # the joint's law needs its leg's three strain gages

    def __post_init__(self) -> None:
        _require(self.min_rad < self.max_rad, f"joint {self.name}: min_rad must be < max_rad")
        _require(
            -math.pi <= self.min_rad and self.max_rad <= math.pi,
            f"joint {self.name}: range must lie within -pi..pi",
        )
        _require(
            self.extensor_valve != self.flexor_valve,
            f"joint {self.name}: extensor and flexor valves must differ",
        )

    def pot_span(self, margin_rad: float) -> tuple[float, float]:
        """The angles the pot's 0 and full-scale counts read (rad): the joint range widened by
        `margin_rad` (`robot.adc.pot_margin_rad`) at each end."""
        return self.min_rad - margin_rad, self.max_rad + margin_rad

    def angle_of_counts(self, counts: float, bits: int, margin_rad: float) -> float:
        """The pot's reading in rad: 0 .. 2^bits - 1 counts span `pot_span(margin_rad)` (lesson
        7.3.2: pot travel = joint range, with margin 0; the simulator's sensors map the other way).
        The margin has no default: a caller that forgets it reads every joint wrong."""
        lo, hi = self.pot_span(margin_rad)
        return lo + (hi - lo) * counts / ((1 << bits) - 1)

    def counts_of_angle(self, angle: float, bits: int, margin_rad: float) -> int:
        """The pot's counts at `angle` (the inverse of `angle_of_counts`, rounded, clipped to
        the ADC's range)."""
        lo, hi = self.pot_span(margin_rad)
        full = (1 << bits) - 1
        return min(max(round((angle - lo) / (hi - lo) * full), 0), full)


# Counts per newton of foot force (fx, fy, fz in the leg frame), one row per gage (IPF, IPT,
# OPT), before the full-scale factor; sim_backend.sensors documents the choice.
DEFAULT_STRAIN_MATRIX: tuple[tuple[float, float, float], ...] = (
    (0.30, 0.00, 1.00),
    (0.80, 0.00, 0.45),
    (0.10, 1.00, 0.15),
)


def _check_strain_calibration(matrix: tuple[tuple[float, ...], ...], full_scale_n: float,
                              prefix: str) -> None:
    """3 x 3, invertible (relative determinant above 1e-6), finite; full scale 1..1e5 N."""
    _require(1.0 <= full_scale_n <= 1e5, f"{prefix}full_scale_n must be 1..1e5 N")
    _require(len(matrix) == 3, f"{prefix}matrix must have 3 rows (IPF, IPT, OPT)")
    for row in matrix:
        _require(len(row) == 3, f"each {prefix}matrix row must have 3 numbers (fx, fy, fz)")
    m = matrix
    det = (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )
    scale = max(abs(v) for row in m for v in row) ** 3
    _require(scale > 0 and abs(det) > 1e-6 * scale, f"{prefix}matrix must be invertible")


@dataclass(frozen=True)
class StrainConfig:
    """The strain gages' calibration, the same for every leg (`robot.strain`): the robot's,
    so the LLC can turn a leg's three counts into its foot force (`llc.control.strain`), and
    the simulator's gage model reads through the same numbers (`sim_backend.sensors`).

    counts = mid + (mid / full_scale_n) M f, mid = (2^bits - 1) / 2, f the foot force (N) in
    the leg frame (`Mechanics.leg_frame_forces`: fixed to the coxa, x outward, y forward, z up
    the coxa); rows of M: IPF, IPT, OPT. A unit row reads half scale at `full_scale_n`."""

    full_scale_n: float = 200.0
    matrix: tuple[tuple[float, float, float], ...] = DEFAULT_STRAIN_MATRIX

    def __post_init__(self) -> None:
        _check_strain_calibration(self.matrix, self.full_scale_n, "")


@dataclass(frozen=True)
class GyroConfig:
    """A rate gyro about the body's z axis on an ADC input of its own (`robot.gyro`): an
    addition beyond the seed's Robot 3, which had no yaw reference (issue 23; docs/ROBOT.md).

    Its output is analog, so it enters as every sensor does: channel `channel` of the ADC
    (which then needs `robot.adc.channels` > `channel`), sampled in the slot table, carried in
    the sensor frame, logged in /llc/ticks. counts = mid + (mid / full_scale_rad_s) rate, mid =
    (2^bits - 1) / 2, rate (rad/s) positive turning left (about +z, the yaw's sense); a reading
    at either rail is a saturated or broken gyro, which the HLC does not integrate."""

    enabled: bool = False
    channel: int = 42
    full_scale_rad_s: float = 2.618  # 150 deg/s reads the top of the range (an ADXRS-class part)

    def __post_init__(self) -> None:
        _require(isinstance(self.enabled, bool), f"gyro.enabled must be true or false, got {self.enabled!r}")
        _require(_is_index(self.channel) and 0 <= self.channel < 64,
                 f"gyro.channel must be 0..63, got {self.channel}")
        _require(math.isfinite(self.full_scale_rad_s) and 0.1 <= self.full_scale_rad_s <= 50.0,
                 f"gyro.full_scale_rad_s must be 0.1..50 rad/s, got {self.full_scale_rad_s}")

    def rate_of_counts(self, counts: float, bits: int) -> float:
        """The rate (rad/s) a reading of `counts` means (no check of the rails: the caller's)."""
        mid = ((1 << bits) - 1) / 2.0
        return (counts - mid) * self.full_scale_rad_s / mid


@dataclass(frozen=True)
class RobotConfig:
    name: str = "Robot 3"
    valves: int = 48
    adc: AdcConfig = field(default_factory=AdcConfig)
    legs: tuple[LegConfig, ...] = ()
    joints: tuple[JointConfig, ...] = ()
    strain: StrainConfig = field(default_factory=StrainConfig)  # the gages' calibration
    gyro: GyroConfig = field(default_factory=GyroConfig)  # off by default: Robot 3 had none

    def __post_init__(self) -> None:
        _require(1 <= self.valves <= 64, f"valves must be 1..64 (one output mask), got {self.valves}")
        _require(len(self.joints) >= 1, "at least one joint is needed")
        leg_names = [leg.name for leg in self.legs]
        _require(len(set(leg_names)) == len(leg_names), "leg names must be unique")
        names = [j.name for j in self.joints]
        _require(len(set(names)) == len(names), "joint names must be unique")
        used_valves: dict[int, str] = {}
        used_channels: dict[int, str] = {}
        for leg in self.legs:
            for ch in leg.strain_channels:
                _claim(used_channels, ch, f"leg {leg.name} strain", self.adc.channels, "channel")
        for joint in self.joints:
            _require(joint.leg in leg_names, f"joint {joint.name}: unknown leg {joint.leg!r}")
            _claim(used_channels, joint.pot_channel, f"joint {joint.name} pot", self.adc.channels, "channel")
            for valve in (joint.extensor_valve, joint.flexor_valve):
                _claim(used_valves, valve, f"joint {joint.name}", self.valves, "valve")
        if self.gyro.enabled:  # its own input: robot.adc.channels must count it
            _claim(used_channels, self.gyro.channel, "gyro", self.adc.channels, "channel")

    def leg(self, name: str) -> LegConfig:
        for leg in self.legs:
            if leg.name == name:
                return leg
        raise KeyError(name)

    def joint_channels(self, index: int) -> tuple[int, ...]:
        """The analog channels joint `index`'s control law needs, pot first."""
        joint = self.joints[index]
        strain = self.leg(joint.leg).strain_channels if joint.uses_leg_strain else ()
        return (joint.pot_channel, *strain)

    def joint_angles(self, raw: Sequence[float]) -> list[float]:
        """Every joint's angle (rad) from a full set of ADC counts (`raw[channel]`), through its
        pot's span with this robot's `adc.pot_margin_rad`."""
        bits, margin = self.adc.bits, self.adc.pot_margin_rad
        return [j.angle_of_counts(raw[j.pot_channel], bits, margin) for j in self.joints]


def _claim(used: dict[int, str], number: int, owner: str, limit: int, what: str) -> None:
    _require(0 <= number < limit, f"{owner}: {what} {number} is outside 0..{limit - 1}")
    _require(number not in used, f"{owner}: {what} {number} is already used by {used.get(number)}")
    used[number] = owner


@dataclass(frozen=True)
class SlotConfig:
    """Which analog channels each tick of the frame samples.

    By default the channels are laid out leg by leg (a leg's three strain gages, then its
    pots), `per_tick` channels on every `spacing`-th tick from `first_tick`: the seed's
    4 kHz peak / 3360 Hz mean sampling (section 6.2). `table`, when given, replaces that:
    one row per sampled tick, `[tick, channel, channel, ...]`.
    """

    spacing: int = 2
    first_tick: int = 0
    per_tick: int = 1
    table: tuple[tuple[int, ...], ...] = ()

    def __post_init__(self) -> None:
        _require(self.spacing >= 1, f"spacing must be >= 1, got {self.spacing}")
        _require(self.first_tick >= 0, f"first_tick must be >= 0, got {self.first_tick}")
        _require(self.per_tick >= 1, f"per_tick must be >= 1, got {self.per_tick}")
        for row in self.table:
            _require(len(row) >= 2, f"table row {list(row)} needs a tick and at least one channel")


@dataclass(frozen=True)
class LlcConfig:
    tick_hz: int = 8000
    pwm_hz: int = 80
    pulse_scheme: PulseScheme = "simple"
    open_delay_s: float = 0.004  # predicted PWM: energize this long before the period
    pfm_pulse_s: float = 0.010  # PFM: the fixed pulse width
    hal: str = "sim"
    frame_queue: int = 64  # completed frames buffered for the logger / link; more are dropped
    # diffuse each valve's fractional duty over its PWM periods (sigma-delta, llc/scheduler.py):
    # every period whole percent, the average the law's float duty; off = plain rounding
    duty_dither: bool = False
    # the per-valve curve tables (`robot3 calibrate valves --out PATH` writes them); "" = the
    # seed's Eq. (21) for every valve. A relative path is taken from the working directory.
    valve_curves: str = ""
    # the LLC goes safe (and takes no session) while more than this fraction of the last
    # second's ticks started over a tick late: stale duties are not driven; 0 = never
    overrun_limit: float = 0.5
    # a tick this many tick periods late or more skips to the current slot, as a masked
    # interrupt fires once when unmasked (llc/runner.py); 0 = run every tick, back to back
    late_skip_ticks: int = 1
    slots: SlotConfig = field(default_factory=SlotConfig)

    def __post_init__(self) -> None:
        _require(250 <= self.tick_hz <= 50_000, f"tick_hz must be 250..50000, got {self.tick_hz}")
        _require(math.isfinite(self.overrun_limit) and 0.0 <= self.overrun_limit <= 1.0,
                 f"overrun_limit must be 0..1 (a fraction of the ticks), got {self.overrun_limit}")
        _require(50 <= self.pwm_hz <= 100, f"pwm_hz must be 50..100 (valve limits), got {self.pwm_hz}")
        _require(0 <= self.late_skip_ticks <= self.tick_hz,
                 f"late_skip_ticks must be 0..tick_hz (0 never skips), got {self.late_skip_ticks}")
        _require(
            self.tick_hz % self.pwm_hz == 0,
            f"tick_hz {self.tick_hz} is not a multiple of pwm_hz {self.pwm_hz}",
        )
        _require(
            0 <= self.open_delay_ticks < self.ticks_per_period,
            f"open_delay_s {self.open_delay_s} must be >= 0 and shorter than one PWM period",
        )
        _require(
            1 <= self.pfm_pulse_ticks <= self.ticks_per_period,
            f"pfm_pulse_s {self.pfm_pulse_s} must be at least one tick and at most one period",
        )
        _require(2 <= self.frame_queue <= 100_000, f"frame_queue must be 2..100000, got {self.frame_queue}")
        _require(
            not (self.duty_dither and self.pulse_scheme == "continuous"),
            "duty_dither works per PWM period: not with pulse_scheme continuous (its law runs every tick)",
        )

    @property
    def ticks_per_period(self) -> int:
        return self.tick_hz // self.pwm_hz

    @property
    def tick_ns(self) -> int:
        return 1_000_000_000 // self.tick_hz

    @property
    def open_delay_ticks(self) -> int:
        return round(self.open_delay_s * self.tick_hz)

    @property
    def pfm_pulse_ticks(self) -> int:
        return round(self.pfm_pulse_s * self.tick_hz)


@dataclass(frozen=True)
class RealtimeConfig:
    """How the real-time clock waits for each tick (the LLC shell, not the core)."""

    spin_s: float = 50e-6  # busy-wait this last stretch before each deadline
    cpu: int = 1  # pin the tick thread to this CPU; -1 leaves it unpinned
    gc_freeze: bool = True  # freeze start-up objects and disable the cyclic GC while ticking
    fifo_priority: int = 80  # SCHED_FIFO priority 1..99; 0 keeps SCHED_OTHER (refused: reported)
    timer_slack_ns: int = 1  # prctl(PR_SET_TIMERSLACK): the kernel's default 50 us wrecks sleeps

    def __post_init__(self) -> None:
        _require(0.0 <= self.spin_s <= 0.01, f"spin_s must be 0..0.01 s, got {self.spin_s}")
        _require(self.cpu >= -1, f"cpu must be -1 or a CPU number, got {self.cpu}")
        _require(0 <= self.fifo_priority <= 99, f"fifo_priority must be 0..99, got {self.fifo_priority}")
        _require(self.timer_slack_ns >= 0, "timer_slack_ns must be >= 0")


@dataclass(frozen=True)
class ValveModelConfig:
    """The seed's electromechanical valve model (Figure 36), shared by every simulated plant.

    `sim_backend.valve` derives the charge time constant and discharge rate from the two
    delays and documents why the threshold is 0.7 (98 % at 80 Hz then stays open).
    """

    open_delay_cold_s: float = 0.004  # energized from cold -> opens (at 100 psig)
    close_delay_full_s: float = 0.001  # de-energized from fully charged -> closes
    threshold: float = 0.7  # fraction of full 'current' at which the valve opens

    def __post_init__(self) -> None:
        _require(0.0 < self.open_delay_cold_s < 0.05, "open_delay_cold_s must be in (0, 0.05) s")
        _require(0.0 < self.close_delay_full_s < 0.05, "close_delay_full_s must be in (0, 0.05) s")
        _require(0.0 < self.threshold < 1.0, "threshold must be in (0, 1)")


@dataclass(frozen=True)
class RigConfig:
    """The seed's Figure 37 test rig ("test bench" in the seed), one per joint: two antagonistic
    simplified cylinders
    (inflate 50/(s+50), exhaust 30/(s+30), 0..supply gauge) moving a lightly damped mass.
    `sim_backend.rig_plant` documents how mass and stiffness follow from these."""

    supply_pa: float = 689_476.0  # 100 psig
    inflate_rate: float = 50.0  # 1/s, first-order pole of a filling chamber
    exhaust_rate: float = 30.0  # 1/s, first-order pole of a venting chamber
    cutoff_hz: float = 10.0  # -3 dB cutoff of the damped mass
    damping_ratio: float = 0.3
    travel_m: float = 0.05  # full-scale travel of the mass seen by the pot (+-travel/2)
    full_force_deflection: float = 0.5  # static deflection under full extensor supply / (travel/2)
    noise_counts: float = 0.0  # ADC noise, standard deviation in counts
    seed: int = 1

    def __post_init__(self) -> None:
        _require(0.0 < self.supply_pa <= 5e6, "supply_pa must be in (0, 5e6] Pa")
        _require(0.0 < self.inflate_rate <= 1e4, "inflate_rate must be in (0, 1e4] 1/s")
        _require(0.0 < self.exhaust_rate <= 1e4, "exhaust_rate must be in (0, 1e4] 1/s")
        _require(0.1 <= self.cutoff_hz <= 1000, "cutoff_hz must be 0.1..1000")
        _require(  # the rig keeps the mass in its complex modal coordinate
            0.0 < self.damping_ratio <= 0.95, "damping_ratio must be in (0, 0.95] (under-damped)"
        )
        _require(0.0 < self.travel_m <= 1.0, "travel_m must be in (0, 1] m")
        _require(
            0.0 < self.full_force_deflection <= 1.0, "full_force_deflection must be in (0, 1]"
        )
        _require(0.0 <= self.noise_counts <= 1000.0, "noise_counts must be 0..1000")
        _require(0 <= self.seed < 2**63, "seed must be 0..2**63-1")


@dataclass(frozen=True)
class PneumaticsConfig:
    """The robot's air system (`sim_backend.pneumatics`, which documents the model): per
    chamber a three-way valve to supply or atmosphere, isothermal air mass in a volume set
    by the piston, compressible orifice flow. Pressures are gauge except `atmosphere_pa`."""

    supply_pa: float = 689_476.0  # 100 psig (seed 6.2)
    atmosphere_pa: float = 101_325.0  # absolute
    temperature_k: float = 293.15  # isothermal air
    inlet_cda_m2: float = 2.3e-6  # effective orifice area supply -> chamber (Cd x A)
    exhaust_cda_m2: float = 2.0e-6  # effective orifice area chamber -> atmosphere
    dead_volume_m3: float = 2.0e-6  # per cylinder and chamber: ports, fittings, tube
    stroke_margin: float = 0.05  # fraction of the stroke left free at each end of the joint range
    substeps: int = 2  # explicit flow-integration steps per advance()
    damping_n_m_s: float = 0.3  # passive viscous joint damping, N m per rad/s
    friction_n: float = 0.0  # Coulomb/stiction force at the piston, N per cylinder
    friction_velocity_rad_s: float = 0.01  # friction is smoothed by tanh(qdot / this)
    seed: int = 1  # seeds the valve-to-valve spread (sim.valve_variability) and manifold_spread
    # The supply network (seed 7.1.1, the G matrix): regulator -> main line -> main manifold
    # -> one branch line per leg -> leg manifold -> that leg's valves. A CdA of 0 makes that
    # line ideal (no droop, no cross-talk): the default, the seed's G = identity.
    supply_line_cda_m2: float = 0.0  # regulator -> main manifold; > 0: supply droop
    manifold_line_cda_m2: float = 0.0  # main manifold -> each leg manifold; > 0: cross-talk in a leg
    main_manifold_volume_m3: float = 3.0e-4  # regulator, main manifold and hose (used when on)
    manifold_volume_m3: float = 4.0e-5  # per leg: manifold block and its hose (used when on)
    manifold_spread: float = 0.0  # per-branch CdA factor uniform in [1 - s, 1 + s], seeded

    def __post_init__(self) -> None:
        _require(0.0 < self.supply_pa <= 5e6, "supply_pa must be in (0, 5e6] Pa gauge")
        _require(1e4 <= self.atmosphere_pa <= 2e5, "atmosphere_pa must be 1e4..2e5 Pa absolute")
        _require(150.0 <= self.temperature_k <= 500.0, "temperature_k must be 150..500 K")
        _require(0.0 < self.inlet_cda_m2 <= 1e-3, "inlet_cda_m2 must be in (0, 1e-3] m^2")
        _require(0.0 < self.exhaust_cda_m2 <= 1e-3, "exhaust_cda_m2 must be in (0, 1e-3] m^2")
        _require(1e-9 <= self.dead_volume_m3 <= 1e-3, "dead_volume_m3 must be 1e-9..1e-3 m^3")
        _require(0.0 <= self.stroke_margin < 0.5, "stroke_margin must be in [0, 0.5)")
        _require(1 <= self.substeps <= 64, f"substeps must be 1..64, got {self.substeps}")
        _require(0.0 <= self.damping_n_m_s <= 1e3, "damping_n_m_s must be 0..1000")
        _require(0.0 <= self.friction_n <= 1e4, "friction_n must be 0..10000 N")
        _require(0.0 < self.friction_velocity_rad_s <= 10.0, "friction_velocity_rad_s must be in (0, 10]")
        _require(0 <= self.seed < 2**63, "seed must be 0..2**63-1")
        _require(0.0 <= self.supply_line_cda_m2 <= 1e-3,
                 "supply_line_cda_m2 must be in [0, 1e-3] m^2 (0 = ideal)")
        _require(0.0 <= self.manifold_line_cda_m2 <= 1e-3,
                 "manifold_line_cda_m2 must be in [0, 1e-3] m^2 (0 = ideal)")
        _require(5e-5 <= self.main_manifold_volume_m3 <= 0.1, "main_manifold_volume_m3 must be 5e-5..0.1 m^3")
        _require(5e-6 <= self.manifold_volume_m3 <= 0.1, "manifold_volume_m3 must be 5e-6..0.1 m^3")
        _require(0.0 <= self.manifold_spread <= 1.0, "manifold_spread must be 0..1")
        # A line into a small node is stiff: the explicit integration (sim_backend.pneumatics)
        # sub-steps the network to stay stable; this bound on line CdA per node volume (1/m)
        # keeps that to about 20 substeps per 1 ms for one such line alone at 293 K.
        ratio = 10.0
        _require(self.supply_line_cda_m2 <= ratio * self.main_manifold_volume_m3,
                 f"supply_line_cda_m2 / main_manifold_volume_m3 must be <= {ratio:g} 1/m "
                 "(a line that large into a volume that small is too stiff to integrate)")
        _require(self.manifold_line_cda_m2 * (1.0 + self.manifold_spread) <= ratio * self.manifold_volume_m3,
                 f"manifold_line_cda_m2 x (1 + manifold_spread) / manifold_volume_m3 must be <= {ratio:g} "
                 "1/m "
                 "(a line that large into a volume that small is too stiff to integrate)")


SensorFaultKind = Literal["slip", "stuck", "saturate_high", "saturate_low", "glitch"]


@dataclass(frozen=True)
class SensorFaultConfig:
    """One injected sensor fault: from `time_s` on, channel `channel` is faulty.

    slip: the reading jumps by `offset_counts` (a slipping pot); stuck: it holds the first
    reading taken at or after `time_s`; saturate_high / saturate_low: it reads full scale / 0;
    glitch: it reads `offset_counts` off for `duration_s` only (a loose connector, a spike on
    the line), then true again — the one fault that passes."""

    channel: int
    kind: SensorFaultKind
    time_s: float = 0.0
    offset_counts: float = 0.0
    duration_s: float = 0.0  # glitch only: how long it lasts (at least one tick)

    def __post_init__(self) -> None:
        _require(0 <= self.channel < 64, f"fault channel must be 0..63, got {self.channel}")
        _require(0.0 <= self.time_s <= 1e6, "fault time_s must be 0..1e6 s")
        _require(abs(self.offset_counts) <= 1e5, "fault offset_counts must be within +-1e5")
        _require(0.0 <= self.duration_s <= 1e6, "fault duration_s must be 0..1e6 s")
        _require(self.duration_s == 0.0 or self.kind == "glitch", "fault duration_s is for a glitch only")


@dataclass(frozen=True)
class SensorsConfig:
    """The robot's pots and strain gages through the 12-bit ADC (`sim_backend.sensors`)."""

    # The simulated gages' true response. Unset (0 / empty, the default): the robot's calibration
    # `robot.strain` (Robot3Config fills them in, so gages and LLC agree by construction); set:
    # gages that differ from what the LLC was told (a miscalibration). A unit row of the matrix
    # reads +-half scale at the full-scale force.
    strain_full_scale_n: float = 0.0
    strain_matrix: tuple[tuple[float, float, float], ...] = ()
    noise_counts: float = 0.0  # Gaussian ADC noise, standard deviation in counts (seeded)
    pot_offset_counts: float = 0.0  # added to every pot reading
    strain_offset_counts: float = 0.0  # added to every strain reading
    lpf_time_constant_s: float = 0.0  # first-order anti-alias filter; 0 = none
    seed: int = 1
    faults: tuple[SensorFaultConfig, ...] = ()

    def __post_init__(self) -> None:
        if self.strain_full_scale_n != 0.0:  # 0: the robot's
            _require(1.0 <= self.strain_full_scale_n <= 1e5,
                     "strain_full_scale_n must be 1..1e5 N (0: robot.strain's)")
        if self.strain_matrix:  # empty: the robot's
            _check_strain_calibration(self.strain_matrix, 1.0, "strain_")
        _require(0.0 <= self.noise_counts <= 1000.0, "noise_counts must be 0..1000")
        _require(abs(self.pot_offset_counts) <= 1e5, "pot_offset_counts must be within +-1e5")
        _require(abs(self.strain_offset_counts) <= 1e5, "strain_offset_counts must be within +-1e5")
        _require(0.0 <= self.lpf_time_constant_s <= 10.0, "lpf_time_constant_s must be 0..10 s")
        _require(0 <= self.seed < 2**63, "seed must be 0..2**63-1")


@dataclass(frozen=True)
class SimGyroConfig:
    """The simulated rate gyro (`sim_backend.gyro`), when `robot.gyro.enabled`: the body's true
    angular velocity about its own z axis through a first-order low-pass (the part's bandwidth),
    plus a constant bias and seeded white noise, into the ADC at `robot.gyro`'s scale."""

    bandwidth_hz: float = 40.0  # the output's low-pass (an ADXRS-class part's filter); 0 = none
    bias_rad_s: float = 0.005  # constant zero-rate offset (0.3 deg/s: an uncalibrated part's)
    noise_rad_s: float = 0.005  # white noise per sample, standard deviation (0.3 deg/s rms)
    seed: int = 1

    def __post_init__(self) -> None:
        _require(math.isfinite(self.bandwidth_hz) and 0.0 <= self.bandwidth_hz <= 2000.0,
                 f"gyro.bandwidth_hz must be 0..2000 Hz, got {self.bandwidth_hz}")
        _require(math.isfinite(self.bias_rad_s) and abs(self.bias_rad_s) <= 1.0,
                 f"gyro.bias_rad_s must be within +-1 rad/s, got {self.bias_rad_s}")
        _require(math.isfinite(self.noise_rad_s) and 0.0 <= self.noise_rad_s <= 1.0,
                 f"gyro.noise_rad_s must be 0..1 rad/s, got {self.noise_rad_s}")
        _require(_is_index(self.seed) and 0 <= self.seed < 2**63, "gyro.seed must be 0..2**63-1")


@dataclass(frozen=True)
class SimConfig:
    valve_variability: float = 0.0  # pinned: spread of valve gain and delay, 0..1
    mechanics_hz: int = 1000  # rigid-body step rate; the valves and air run at the tick rate
    spread_ticks: int = 2  # the rigid-body step runs this many ticks after the air's (sim_hal)
    truth_hz: int = 100  # plant truth rows per second for the log (sim_backend/truth.py); 0 = none
    suspended: bool = False  # body held in the air (air-walking)
    payload_kg: float = 0.0  # a mass hanging on cables under the body (push-ups: 13.6)
    joint_damping: float = 0.0  # passive viscous damping of every joint, N·m·s/rad
    rest_s: float = 0.0  # settle this long unpowered before t = 0: start at rest on the ground
    # external shoves on the body: (time_s, fx_n, fy_n, fz_n, duration_s), world frame
    shoves: tuple[tuple[float, float, float, float, float], ...] = ()
    terrain_steps: tuple[tuple[float, float], ...] = ()  # (x_m, height_m): ground height from x on
    seed: int = 1
    pneumatics: PneumaticsConfig = field(default_factory=PneumaticsConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    gyro: SimGyroConfig = field(default_factory=SimGyroConfig)

    def __post_init__(self) -> None:
        _require(0.0 <= self.valve_variability <= 1.0, "valve_variability must be 0..1")
        _require(100 <= self.mechanics_hz <= 10_000, "mechanics_hz must be 100..10000")
        _require(0 <= self.spread_ticks <= 64, "spread_ticks must be 0..64")
        _require(self.truth_hz >= 0 and (self.truth_hz == 0 or self.mechanics_hz % self.truth_hz == 0),
                 f"truth_hz must be 0 or divide mechanics_hz {self.mechanics_hz}, got {self.truth_hz}")
        _require(0.0 <= self.payload_kg <= 100.0, "payload_kg must be 0..100")
        _require(0.0 <= self.joint_damping <= 100.0, "joint_damping must be 0..100")
        _require(math.isfinite(self.rest_s) and 0.0 <= self.rest_s <= 60.0, "rest_s must be 0..60 s")
        _require(not (self.suspended and self.payload_kg > 0), "suspended and payload_kg exclude each other")
        for i, (t, fx, fy, fz, d) in enumerate(self.shoves):
            _require(t >= 0 and d > 0, f"shoves[{i}]: time_s must be >= 0 and duration_s > 0")
            _require(max(abs(fx), abs(fy), abs(fz)) <= 1e4, f"shoves[{i}]: force above 10 kN")
        xs = [x for x, _ in self.terrain_steps]
        _require(xs == sorted(set(xs)), "terrain_steps: x_m must be strictly increasing")
        _require(all(abs(h) <= 0.5 for _, h in self.terrain_steps), "terrain_steps: |height_m| <= 0.5")
        _require(0 <= self.seed < 2**63, "seed must be 0..2**63-1")


@dataclass(frozen=True)
class LinkConfig:
    """The HLC<->LLC serial link (protocol/session.py): timing is counted in PWM periods."""

    port: str = "loop://"  # pyserial URL or device path; the daemons' --port overrides it
    baud: int = 115200
    watchdog_periods: int = 4  # LLC goes safe after this many periods without a valid command
    silence_periods: int = 4  # HLC declares the link lost after this many without a sensor frame
    hello_periods: int = 8  # an unanswered HELLO is repeated this often
    credit_window: int = 8  # command frames the LLC can hold between two periods (<= 15)
    retransmit_periods: int = 3  # an unacknowledged transaction is sent again after this many
    max_retries: int = 5  # then it fails (reported, never blocks the control loop)
    status_periods: int = 8  # LLC_STATUS every this many periods (10 Hz at 80 Hz PWM)
    auth_key_file: str = ""  # HMAC key for links that cross a network; "" = no authentication
    repair_single_bit: bool = True  # receivers put one-bit errors right from the CRC syndrome
    # the LLC refuses FOOT_FORCES and JOINT_SETPOINTS computed from a sensor frame more than this
    # many periods before the period that takes them (protocol/freshness.py); 1 = a loop that keeps up
    max_command_age_periods: int = 3

    def __post_init__(self) -> None:
        _require(1200 <= self.baud <= 12_000_000, f"link.baud must be 1200..12000000, got {self.baud}")
        _require(1 <= self.watchdog_periods <= 1000, "link.watchdog_periods must be 1..1000")
        _require(1 <= self.silence_periods <= 1000, "link.silence_periods must be 1..1000")
        _require(1 <= self.hello_periods <= 1000, "link.hello_periods must be 1..1000")
        _require(1 <= self.credit_window <= 15, "link.credit_window must be 1..15 (a 4-bit field)")
        _require(1 <= self.retransmit_periods <= 1000, "link.retransmit_periods must be 1..1000")
        _require(0 <= self.max_retries <= 100, "link.max_retries must be 0..100")
        _require(1 <= self.status_periods <= 10_000, "link.status_periods must be 1..10000")
        _require(1 <= self.max_command_age_periods <= 255,
                 "link.max_command_age_periods must be 1..255 (the reference is one byte)")
        _require(bool(self.port), "link.port must not be empty")


@dataclass(frozen=True)
class LogConfig:
    """MCAP logging (`mcaplog/`): how files are written; what is logged is the catalog's."""

    flush_ms: int = 250  # a crash loses at most this much log time
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    chunk_kib: int = 512  # a chunk also closes at this size
    rotate_mb: float = 0.0  # start a new file past this size; 0 = never
    rotate_s: float = 0.0  # start a new file after this much log time; 0 = never
    buffer_mb: float = 4.0  # records held for a writer that is behind; past it they are dropped

    def __post_init__(self) -> None:
        _require(10 <= self.flush_ms <= 10_000, f"flush_ms must be 10..10000, got {self.flush_ms}")
        _require(16 <= self.chunk_kib <= 65_536, f"chunk_kib must be 16..65536, got {self.chunk_kib}")
        _require(self.rotate_mb == 0 or self.rotate_mb >= 1, "rotate_mb must be 0 (never) or >= 1")
        _require(self.rotate_s == 0 or self.rotate_s >= 1, "rotate_s must be 0 (never) or >= 1")
        _require(0.25 <= self.buffer_mb <= 1024, f"buffer_mb must be 0.25..1024, got {self.buffer_mb}")


@dataclass(frozen=True)
class CalibrationConfig:
    """`robot3 calibrate valves --hal NAME` on hardware (`llc.load_cell_stand`): the load cell in
    line with the fixed joint's cylinder, read as one more analog channel."""

    load_cell_channel: int = -1  # ADC channel of the load cell; -1: none wired
    load_cell_newtons_per_count: float = 1.0  # N per count, positive = the cylinder pushing
    load_cell_offset_counts: float = 2048.0  # the reading at zero force
    settle_periods: int = 40  # PWM periods at each duty before averaging (0.5 s at 80 Hz)
    average_periods: int = 40  # whole periods the force is averaged over

    def __post_init__(self) -> None:
        _require(self.load_cell_channel >= -1, "load_cell_channel must be a channel number, or -1 for none")
        _require(math.isfinite(self.load_cell_newtons_per_count) and self.load_cell_newtons_per_count != 0.0,
                 "load_cell_newtons_per_count must be finite and not 0")
        _require(math.isfinite(self.load_cell_offset_counts), "load_cell_offset_counts must be finite")
        _require(1 <= self.settle_periods <= 10_000, "settle_periods must be 1..10000")
        _require(1 <= self.average_periods <= 10_000, "average_periods must be 1..10000")


@dataclass(frozen=True)
class GpiodConfig:
    """The `gpiod` HAL backend (`hal/gpiod_backend.py`): valve outputs on Linux GPIO lines."""

    chip: str = "/dev/gpiochip0"  # the GPIO character device
    lines: tuple[int, ...] = ()  # line offset of valve 0, 1, ...; () = offsets 0 .. valves - 1
    active_low: bool = False  # the valve drivers energize on a low line
    write_path: Literal["ioctl", "binding"] = "ioctl"  # the direct line-set ioctl, or set_values
    skip_unchanged: bool = True  # no system call for a tick whose mask equals the last one
    consumer: str = "robot3-llc"  # the label the kernel shows for the requested lines

    def __post_init__(self) -> None:
        _require(isinstance(self.chip, str) and self.chip.startswith("/") and "\0" not in self.chip,
                 "hal.gpiod.chip must be an absolute device path")
        _require(all(isinstance(o, int) and 0 <= o < 65536 for o in self.lines),
                 "hal.gpiod.lines must be line offsets 0..65535")
        _require(len(set(self.lines)) == len(self.lines), "hal.gpiod.lines must not repeat an offset")
        _require(self.write_path in ("ioctl", "binding"), "hal.gpiod.write_path must be ioctl or binding")
        _require(0 < len(self.consumer) <= 31, "hal.gpiod.consumer must be 1..31 characters")


@dataclass(frozen=True)
class SpidevConfig:
    """The `spidev` HAL backend (`hal/spidev_backend.py`): analog inputs from SPI ADCs, one
    chip per SPI device; channel c is input c % 8 of chip `devices[c // 8]`."""

    chip: Literal["mcp3208", "ads8688"] = "mcp3208"  # the ADC codec, the same for every chip
    # (bus, chip select) of each chip: /dev/spidev<bus>.<cs>; 6 x 8 inputs >= robot.adc.channels
    devices: tuple[tuple[int, int], ...] = ((0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (0, 5))
    speed_hz: int = 0  # SPI clock; 0 = the chip's maximum (MCP3208 2 MHz at 5 V, ADS8688 17 MHz)
    call_overhead_us: float = 20.0  # estimate: one SPI_IOC_MESSAGE ioctl's fixed cost
    transfer_gap_us: float = 10.0  # chip select high between two conversions of one ioctl
    # ADS8688 only: the range code open writes to every input (6: 0..1.25 x VREF = 0-5.12 V,
    # 5: 0..2.5 x VREF = 0-10.24 V); the bipolar ranges (0-3) give offset-binary counts, refused
    ads8688_range: int = 6

    def __post_init__(self) -> None:
        _require(self.chip in ("mcp3208", "ads8688"), "hal.spidev.chip must be mcp3208 or ads8688")
        _require(1 <= len(self.devices) <= 16, "hal.spidev.devices must list 1..16 [bus, cs] pairs")
        _require(all(0 <= bus <= 255 and 0 <= cs <= 255 for bus, cs in self.devices),
                 "hal.spidev.devices: bus and chip select must be 0..255")
        _require(len(set(self.devices)) == len(self.devices), "hal.spidev.devices must not repeat a device")
        _require(self.speed_hz == 0 or 10_000 <= self.speed_hz <= 100_000_000,
                 "hal.spidev.speed_hz must be 0 (the chip's maximum) or 10000..100000000")
        _require(math.isfinite(self.call_overhead_us) and 0.0 <= self.call_overhead_us <= 1000.0,
                 "hal.spidev.call_overhead_us must be 0..1000 us")
        _require(math.isfinite(self.transfer_gap_us) and 0.0 <= self.transfer_gap_us <= 1000.0,
                 "hal.spidev.transfer_gap_us must be 0..1000 us")
        _require(self.ads8688_range in (5, 6),
                 "hal.spidev.ads8688_range must be 5 (0-10.24 V) or 6 (0-5.12 V): the LLC reads "
                 "unipolar counts")


@dataclass(frozen=True)
class ComediConfig:
    """The `comedi` HAL backend (`hal/comedi_backend.py`): analog in and valve outputs on a
    comedi data-acquisition card."""

    device: str = "/dev/comedi0"  # the comedi device node
    ai_subdevice: int = -1  # the analog input subdevice; -1 = the first of type AI
    dio_subdevices: tuple[int, ...] = ()  # the valves' subdevices, in order; () = every DIO one
    ai_range: int = 0  # the AI range index (comedi_get_range lists them); the same for every channel
    aref: str = "ground"  # the analog reference: ground, common or diff
    active_low: bool = False  # the valve drivers energize on a low line
    conversion_us: float = 10.0  # ESTIMATE: one AI conversion, mux settling included
    call_overhead_us: float = 10.0  # ESTIMATE: one comedi_do_insnlist ioctl beside the conversions

    def __post_init__(self) -> None:
        _require(isinstance(self.device, str) and self.device.startswith("/") and "\0" not in self.device,
                 f"hal.comedi.device must be an absolute device path, got {self.device!r}")
        _require(_is_index(self.ai_subdevice) and self.ai_subdevice >= -1,
                 f"hal.comedi.ai_subdevice must be an index >= 0 or -1 (find), got {self.ai_subdevice!r}")
        _require(all(_is_index(s) and 0 <= s < 256 for s in self.dio_subdevices),
                 f"hal.comedi.dio_subdevices must be indices 0..255, got {list(self.dio_subdevices)}")
        _require(len(set(self.dio_subdevices)) == len(self.dio_subdevices),
                 f"hal.comedi.dio_subdevices must not repeat a subdevice, got {list(self.dio_subdevices)}")
        _require(self.ai_subdevice not in self.dio_subdevices,
                 f"hal.comedi.ai_subdevice {self.ai_subdevice} is also listed in dio_subdevices")
        _require(_is_index(self.ai_range) and 0 <= self.ai_range <= 255,
                 f"hal.comedi.ai_range must be a range index 0..255, got {self.ai_range!r}")
        _require(self.aref in ("ground", "common", "diff"),
                 f"hal.comedi.aref must be ground, common or diff, got {self.aref!r}")
        _require(isinstance(self.active_low, bool), "hal.comedi.active_low must be true or false")
        _require(math.isfinite(self.conversion_us) and 0.0 < self.conversion_us <= 10_000.0,
                 f"hal.comedi.conversion_us must be > 0 and <= 10000 us, got {self.conversion_us}")
        _require(math.isfinite(self.call_overhead_us) and 0.0 <= self.call_overhead_us <= 10_000.0,
                 f"hal.comedi.call_overhead_us must be 0..10000 us, got {self.call_overhead_us}")


@dataclass(frozen=True)
class CanopenConfig:
    """The `canopen` HAL backend (`hal/canopen_backend.py`): valves and analog inputs on one
    CiA 401 I/O module over CAN (python-can + canopen)."""

    interface: str = "socketcan"  # python-can interface name
    channel: str = "can0"  # python-can channel
    bitrate: int = 1_000_000  # bit/s; also the basis of max_tick_hz
    node_id: int = 1  # the I/O module's CANopen node-ID
    eds: str = ""  # the module's EDS file; "" = the built-in minimal CiA 401 dictionary
    rpdo: int = 1  # the module's RPDO number carrying 0x6200 (the outputs)
    tpdo_first: int = 1  # the module's first TPDO number carrying 0x6401 (the inputs)
    tpdo_cob_ids: tuple[int, ...] = ()  # COB-ID of each input TPDO; () = the scheme above
    sync_period_s: float = 0.0  # 0 = one SYNC per read_channels; > 0 = cyclic SYNC
    sdo_timeout_s: float = 0.5  # one SDO transfer at open
    sdo_setup: bool = True  # configure PDOs, 0x6206/0x6207 and 0x1016 by SDO at open
    heartbeat_ms: int = 50  # master heartbeat period; the module times out at 3x; 0 = none
    master_node_id: int = 127  # the node-ID of this host's heartbeat (COB-ID 0x700 + id)
    close_state: Literal["PRE-OPERATIONAL", "STOPPED"] = "PRE-OPERATIONAL"  # NMT at close
    analog_signed: bool = False  # read 0x6401 as INTEGER16 (negative -> 0), else as 16 raw bits
    analog_shift: int = -1  # count = value >> analog_shift; -1 = 16 - robot.adc.bits
    max_bus_load: float = 0.5  # the fraction of the bit rate the cyclic traffic may take
    stale_reads: int = 50  # a read fails after this many reads with no TPDO; 0 = never

    def __post_init__(self) -> None:
        _require(isinstance(self.interface, str) and self.interface != "",
                 "hal.canopen.interface must name a python-can interface (socketcan, pcan, ...)")
        _require(isinstance(self.channel, str) and self.channel != "", "hal.canopen.channel must be set")
        _require(10_000 <= self.bitrate <= 1_000_000,
                 f"hal.canopen.bitrate must be 10000..1000000 bit/s, got {self.bitrate}")
        _require(1 <= self.node_id <= 127, f"hal.canopen.node_id must be 1..127, got {self.node_id}")
        _require(isinstance(self.eds, str) and "\0" not in self.eds, "hal.canopen.eds must be a path or \"\"")
        _require(1 <= self.rpdo <= 512, f"hal.canopen.rpdo must be 1..512, got {self.rpdo}")
        _require(1 <= self.tpdo_first <= 512, f"hal.canopen.tpdo_first must be 1..512, got {self.tpdo_first}")
        _require(all(isinstance(c, int) and 0x181 <= c <= 0x57F for c in self.tpdo_cob_ids),
                 "hal.canopen.tpdo_cob_ids must be 11-bit PDO COB-IDs 0x181..0x57F")
        _require(len(set(self.tpdo_cob_ids)) == len(self.tpdo_cob_ids),
                 "hal.canopen.tpdo_cob_ids must not repeat a COB-ID")
        _require(math.isfinite(self.sync_period_s) and (self.sync_period_s == 0.0
                                                       or 0.0005 <= self.sync_period_s <= 1.0),
                 f"hal.canopen.sync_period_s must be 0 (one SYNC per read) or 0.0005..1 s, "
                 f"got {self.sync_period_s}")
        _require(math.isfinite(self.sdo_timeout_s) and 0.01 <= self.sdo_timeout_s <= 10.0,
                 f"hal.canopen.sdo_timeout_s must be 0.01..10 s, got {self.sdo_timeout_s}")
        _require(0 <= self.heartbeat_ms <= 20_000, f"hal.canopen.heartbeat_ms must be 0..20000, "
                 f"got {self.heartbeat_ms}")
        _require(1 <= self.master_node_id <= 127 and self.master_node_id != self.node_id,
                 "hal.canopen.master_node_id must be 1..127 and differ from node_id")
        _require(self.close_state in ("PRE-OPERATIONAL", "STOPPED"),
                 "hal.canopen.close_state must be PRE-OPERATIONAL or STOPPED")
        _require(self.analog_shift == -1 or 0 <= self.analog_shift <= 15,
                 f"hal.canopen.analog_shift must be -1 (16 - adc bits) or 0..15, got {self.analog_shift}")
        _require(math.isfinite(self.max_bus_load) and 0.05 <= self.max_bus_load <= 1.0,
                 f"hal.canopen.max_bus_load must be 0.05..1, got {self.max_bus_load}")
        _require(0 <= self.stale_reads <= 1_000_000, "hal.canopen.stale_reads must be 0..1000000")


@dataclass(frozen=True)
class PairConfig:
    """The `pair` HAL backend (`hal/paired.py`): one backend's inputs with another's outputs."""

    inputs: str = "spidev"  # the backend whose analog channels are read
    outputs: str = "gpiod"  # the backend whose digital outputs drive the valves

    def __post_init__(self) -> None:
        for side in ("inputs", "outputs"):
            name = getattr(self, side)
            _require(isinstance(name, str) and name != "" and name != "pair",
                     f"hal.pair.{side} must name a backend other than pair, got {name!r}")


@dataclass(frozen=True)
class PlantProcessConfig:
    """The `plant` HAL backend (`hal/plant_process.py`): the simulated robot in its own process
    (`robot3 plant`, `sim_backend/plant_server.py`), joined to the LLC by a shared file."""

    path: str = "/dev/shm/robot3-plant"  # the shared memory both map (hal/plant_shm.py)
    capacity: int = 65536  # valve-mask changes the ring holds: 8 s of one a tick
    poll_s: float = 0.0005  # the plant process looks for new ticks this often (it never spins)
    stale_ms: float = 500.0  # a read of samples older than this faults: the plant has stopped
    # the LLC is stalled when its latest tick is older than this on the wall clock: the plant
    # then lives on through the stall on the outputs it holds, as the robot would (plant_server)
    hold_ms: float = 2.0

    def __post_init__(self) -> None:
        _require(isinstance(self.path, str) and self.path.startswith("/") and "\0" not in self.path,
                 "hal.plant.path must be an absolute path")
        _require(1024 <= self.capacity <= 1 << 24, "hal.plant.capacity must be 1024..16777216")
        _require(1e-5 <= self.poll_s <= 0.01, "hal.plant.poll_s must be 10 us .. 10 ms")
        _require(10.0 <= self.stale_ms <= 60_000.0, "hal.plant.stale_ms must be 10 .. 60000 ms")
        _require(0.5 <= self.hold_ms <= 1000.0, "hal.plant.hold_ms must be 0.5 .. 1000 ms")


@dataclass(frozen=True)
class HalConfig:
    """Settings of the hardware backends, one sub-section each (`llc.hal` picks the backend)."""

    gpiod: GpiodConfig = field(default_factory=GpiodConfig)
    spidev: SpidevConfig = field(default_factory=SpidevConfig)
    comedi: ComediConfig = field(default_factory=ComediConfig)
    canopen: CanopenConfig = field(default_factory=CanopenConfig)
    pair: PairConfig = field(default_factory=PairConfig)
    plant: PlantProcessConfig = field(default_factory=PlantProcessConfig)


@dataclass(frozen=True)
class GaitConfig:
    """Cruse leg coordination (`hlc/gait/`, seed Appendix). Positions along the step axis are
    normalised: 1 = AEP, 0 = nominal PEP, so one unit = `stance_length_m`. PEP shifts are in the
    same units, anterior positive. Formulas and sources: hlc/gait/cruse.py."""

    stance_length_m: float = 0.12  # AEP to nominal PEP along the step axis
    swing_duration_s: float = 0.30  # PEP -> AEP return time
    lift_height_m: float = 0.05  # swing apex above the stance line
    posterior_limit: float = -0.25  # stance never goes behind this; an inhibited leg waits there
    min_stance: float = 0.30  # a leg swings no sooner than this far behind its AEP
    m1_ipsi: float = 3.0  # mechanism 1, caudal -> rostral: PEP shift back while the sender swings
    m1_contra: float = 3.0  # mechanism 1 between the legs of a segment
    m1_caudal: float = 3.0  # mechanism 1 rostral -> caudal too (an addition to Cruse's network)
    m2_ipsi: float = 0.5  # mechanism 2, caudal -> rostral: PEP shift forward after touch-down
    m2_contra: float = 0.3
    m2_window_s: float = 0.10  # how long after the sender's touch-down mechanism 2 acts
    m3_ipsi: float = 0.5  # mechanism 3, rostral -> caudal: PEP shift forward late in the sender's stance
    m3_contra: float = 0.3
    m3_threshold: float = 0.5  # sender's stance progress (0 at AEP, 1 at PEP) where mechanism 3 starts
    swing_stiffness_n_m: float = 150.0  # Cartesian spring pulling a swinging foot to its set-point
    swing_damping_n_s_m: float = 10.0  # and its damper, both through FOOT_FORCES (tau = -J^T F)
    # a foot is loaded from this strain-gage force up its coxa on (`hlc.posture.foot_loads`): the
    # gait's early touch-down and the estimate's footholds. 0 (the default) = no sensing, the
    # plan's timing alone; on (10 N): the walk's odometry reads 0.95 of the distance, not 0.70,
    # but a turn's heading under-reads (7-8 deg on a 90) and the terrain fares worse
    # (docs/ROBOT.md, "Steering": measured, not yet a default)
    touchdown_force_n: float = 0.0
    # a loaded swinging foot has touched down when its set-point is no more than this above the
    # foot: it met the ground it was being lowered to, not a drag or a stub on the way
    touchdown_margin_m: float = 0.01

    def __post_init__(self) -> None:
        _require(0.01 <= self.stance_length_m <= 0.5, "gait.stance_length_m must be 0.01..0.5 m")
        _require(0.05 <= self.swing_duration_s <= 5.0, "gait.swing_duration_s must be 0.05..5 s")
        _require(0.0 <= self.lift_height_m <= 0.3, "gait.lift_height_m must be 0..0.3 m")
        _require(-1.0 <= self.posterior_limit <= 0.0, "gait.posterior_limit must be -1..0")
        _require(0.0 <= self.min_stance < 1.0 - self.posterior_limit,
                 "gait.min_stance must be 0.. the AEP-to-posterior-limit distance")
        for name in ("m1_ipsi", "m1_contra", "m1_caudal", "m2_ipsi", "m2_contra", "m3_ipsi", "m3_contra"):
            value = getattr(self, name)
            _require(math.isfinite(value) and 0.0 <= value <= 10.0, f"gait.{name} must be 0..10, got {value}")
        _require(0.0 <= self.m2_window_s <= 5.0, "gait.m2_window_s must be 0..5 s")
        _require(0.0 <= self.m3_threshold < 1.0, "gait.m3_threshold must be 0..<1")
        _require(math.isfinite(self.swing_stiffness_n_m) and 0.0 <= self.swing_stiffness_n_m <= 1e4,
                 "gait.swing_stiffness_n_m must be 0..10000")
        _require(math.isfinite(self.swing_damping_n_s_m) and 0.0 <= self.swing_damping_n_s_m <= 1e3,
                 "gait.swing_damping_n_s_m must be 0..1000")
        _require(math.isfinite(self.touchdown_force_n) and 0.0 <= self.touchdown_force_n <= 1e3,
                 "gait.touchdown_force_n must be 0..1000 N")
        _require(math.isfinite(self.touchdown_margin_m) and 0.0 <= self.touchdown_margin_m <= 0.1,
                 "gait.touchdown_margin_m must be 0..0.1 m")


@dataclass(frozen=True)
class PostureConfig:
    """Posture control (`hlc/posture/`, seed chapter 3): the virtual springs and dampers from the
    body to its target pose, and the force distribution's limits. Stiffness N/m or N m/rad,
    damping N s/m or N m s/rad. Formulas: hlc/posture/virtual_model.py, distribution.py."""

    weight_n: float = 133.4  # feed-forward vertical force: the robot's weight (13.6 kg)
    payload_kg: float = 0.0  # a load the body carries (a hanging payload): its weight is added
    k_height: float = 2000.0  # spring on height error
    d_height: float = 200.0
    k_lateral: float = 1000.0  # y, body heading frame
    d_lateral: float = 150.0
    k_fore: float = 1000.0  # x (fore-aft), body heading frame
    d_fore: float = 150.0
    k_roll: float = 150.0
    d_roll: float = 15.0
    k_pitch: float = 150.0
    d_pitch: float = 15.0
    k_yaw: float = 50.0
    d_yaw: float = 5.0
    min_fz_n: float = 10.0  # F_z is clamped to min_fz_n..max_fz_n before distribution
    max_fz_n: float = 400.0
    max_push_ratio: float = 1.0  # |(c*_x, c*_y)| cap on the minimum-torque push direction
    ramp_s: float = 0.15  # a leg's stance weight ramps 0 <-> 1 over this time (seed 4.2)

    def __post_init__(self) -> None:
        for name in ("weight_n", "k_height", "d_height", "k_lateral", "d_lateral", "k_fore", "d_fore",
                     "k_roll", "d_roll", "k_pitch", "d_pitch", "k_yaw", "d_yaw", "max_push_ratio"):
            value = getattr(self, name)
            _require(math.isfinite(value) and 0.0 <= value <= 1e6,
                     f"posture.{name} must be 0..1e6, got {value}")
        _require(0.0 < self.min_fz_n < self.max_fz_n <= 1e4, "posture: need 0 < min_fz_n < max_fz_n <= 1e4 N")
        _require(0.0 <= self.ramp_s <= 10.0, "posture.ramp_s must be 0..10 s")
        _require(math.isfinite(self.payload_kg) and 0.0 <= self.payload_kg <= 100.0,
                 "posture.payload_kg must be 0..100 kg")

    @property
    def supported_n(self) -> float:
        """The feed-forward F_z: the robot's weight and the payload's."""
        return self.weight_n + 9.81 * self.payload_kg


IK_RUNTIMES = ("tracker", "network")


@dataclass(frozen=True)
class IkConfig:
    """Inverse kinematics (`hlc/ik/`, seed chapter 5): the trained network file that `robot3 ik
    train` writes and `robot3 ik eval` reads (hlc/ik/network.py), and which IK the HLC's
    set-points come from: the exact minimum strain energy tracker (hlc/ik/tracker.py) or, as on
    Robot 3, the network (hlc/ik/network_ik.py).

    `weights` is a path; a relative one is taken from the folder of the config file that gives
    it (the packaged config's `robot3_ik.json` is the network shipped beside it, trained for
    the packaged Robot 3), one given with `--set` from the working directory; the loaded
    config holds it absolute (`config.loader.PATH_KEYS`). Only the network runtime and `robot3
    ik eval` read the file, and refuse one trained for other legs (`network.check_trained_for`)."""

    weights: str = ""  # path of the network's JSON weights ("" = none); relative: see above
    runtime: str = "tracker"  # "tracker" (exact) or "network" (needs weights)

    def __post_init__(self) -> None:
        _require(isinstance(self.weights, str) and "\0" not in self.weights,
                 "ik.weights must be a path string")
        _require(self.runtime in IK_RUNTIMES, f"ik.runtime must be one of {', '.join(IK_RUNTIMES)}, "
                 f"got {self.runtime!r}")
        _require(self.runtime != "network" or bool(self.weights),
                 "ik.runtime = \"network\" needs ik.weights (a file `robot3 ik train` wrote)")


@dataclass(frozen=True)
class JointGainsConfig:
    """What the HLC's posture scenarios ask of every joint's LLC law (GAINS, PARAM_SET)."""

    stiffness_n_m_rad: float = 10.0  # K of the joint springs about the IK's set-points
    damping_n_m_s: float = 0.5  # B: damps the body's sway after a shove
    coactivation_pct: float = 40.0  # both valves' base duty (seed 7.1.1: stiffness and damping)
    # a swinging leg's joints (the walking scenarios): K_j = max(K, this x (B_p + B)), B_p the
    # joint's measured pneumatic damping (`hlc.airwalk.pneumatic_damping_n_m_s`), so that none
    # trails its set-point by more than 1 / this in the air; stance keeps K. 0 = K throughout
    swing_bandwidth_rad_s: float = 0.0

    def __post_init__(self) -> None:
        _require(math.isfinite(self.swing_bandwidth_rad_s) and 0.0 <= self.swing_bandwidth_rad_s <= 100.0,
                 "joints.swing_bandwidth_rad_s must be 0..100")
        _require(math.isfinite(self.stiffness_n_m_rad) and 0.0 <= self.stiffness_n_m_rad <= 1e3,
                 "joints.stiffness_n_m_rad must be 0..1000")
        _require(math.isfinite(self.damping_n_m_s) and 0.0 <= self.damping_n_m_s <= 1e3,
                 "joints.damping_n_m_s must be 0..1000")
        _require(math.isfinite(self.coactivation_pct) and 0.0 <= self.coactivation_pct <= 100.0,
                 "joints.coactivation_pct must be 0..100")


@dataclass(frozen=True)
class RecoveryConfig:
    """What the HLC does when the LLC disables a joint for its sensor (`hlc.posture_scenarios`)."""

    # ENABLEs that re-arm the joints a sensor fault disabled, at most this many in any minute
    # (0: never; the joints stay disabled). A glitch passes and the robot carries on; a pot
    # that really slipped faults again at once, and after these the HLC leaves it disabled.
    sensor_rearms_per_minute: int = 3

    def __post_init__(self) -> None:
        _require(0 <= self.sensor_rearms_per_minute <= 60,
                 "hlc.recovery.sensor_rearms_per_minute must be 0..60")


@dataclass(frozen=True)
class StandConfig:
    """Standing (`hlc.behaviours`): the body's height above the feet and the rise from rest."""

    height_m: float = 0.20
    rise_s: float = 1.5

    def __post_init__(self) -> None:
        _require(math.isfinite(self.height_m) and 0.10 <= self.height_m <= 0.26,
                 "stand.height_m must be 0.10..0.26")
        _require(math.isfinite(self.rise_s) and 0.0 <= self.rise_s <= 30.0, "stand.rise_s must be 0..30 s")


@dataclass(frozen=True)
class AirwalkConfig:
    """The `airwalk` scenario (`hlc.posture_scenarios`): a tripod with the body suspended, every
    foot following its path by position control alone, with set-point tracking on every joint
    (`llc.control.tracking`: velocity feed-forward B_v = B_p + B, and integral action)."""

    speed_m_s: float = 0.06  # the tripod's (body-frame) speed: stance length / stance time
    swing_s: float = 2.0  # swing time = stance time (a tripod)
    foot_depth_m: float = 0.22  # the stance line below the shoulders (joints clear of their limits)
    stiffness_n_m_rad: float = 20.0  # K, at least
    # K_j = max(K, bandwidth x (B_p + B)): the same crossover for every joint (its loop is an
    # integrator of gain 1 / (B_p + B)), so a rear leg is as quick as a front one
    bandwidth_rad_s: float = 10.0
    integral_per_s: float = 4.0  # K_i = this x K_j
    ff_lead_s: float = 0.0375  # the velocity feed-forward's lead (the valves' transport delay)
    # each joint's apparent pneumatic damping B_p, N m s/rad, in config joint order, measured in
    # air at this K, [hlc.joints] B and coactivation by `robot3 calibrate joints`; () = none
    pneumatic_damping_n_m_s: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        _require(math.isfinite(self.speed_m_s) and 0.0 < self.speed_m_s <= 1.0,
                 "airwalk.speed_m_s must be 0..1")
        _require(math.isfinite(self.swing_s) and 0.1 <= self.swing_s <= 10.0,
                 "airwalk.swing_s must be 0.1..10")
        _require(math.isfinite(self.foot_depth_m) and 0.10 <= self.foot_depth_m <= 0.26,
                 "airwalk.foot_depth_m must be 0.10..0.26")
        _require(math.isfinite(self.stiffness_n_m_rad) and 0.0 <= self.stiffness_n_m_rad <= 1e3,
                 "airwalk.stiffness_n_m_rad must be 0..1000")
        _require(math.isfinite(self.bandwidth_rad_s) and 0.0 <= self.bandwidth_rad_s <= 100.0,
                 "airwalk.bandwidth_rad_s must be 0..100")
        _require(math.isfinite(self.integral_per_s) and 0.0 <= self.integral_per_s <= 10.0,
                 "airwalk.integral_per_s must be 0..10")
        _require(math.isfinite(self.ff_lead_s) and 0.0 <= self.ff_lead_s <= 0.2,
                 "airwalk.ff_lead_s must be 0..0.2 s (the LLC's PARAM_SET range)")
        for i, b in enumerate(self.pneumatic_damping_n_m_s):
            _require(math.isfinite(b) and 0.0 <= b <= 99.0,
                     f"airwalk.pneumatic_damping_n_m_s[{i}] must be 0..99 (B_p + B within the LLC's 100)")


@dataclass(frozen=True)
class CommandConfig:
    """The velocity command's limits (`hlc.command`): what the HLC takes from a scenario's plan
    or (later) a teleop source, body frame: forward and sideways speed (m/s), yaw rate (rad/s,
    positive turning left). A command beyond a limit is clamped, a non-finite one refused; the
    gait follows the limiter's output, which moves towards the newest command at most at the
    accelerations below. Reasons for each number: hlc/command.py."""

    max_forward_m_s: float = 0.12  # |vx|: the fastest foot's limit below at a straight walk
    max_sideways_m_s: float = 0.06  # |vy|: half of it (sideways the femur/tibia reach is shorter)
    max_yaw_rate_rad_s: float = 0.35  # the front feet (0.28 m out) at 0.1 m/s turning in place
    max_foot_speed_m_s: float = 0.12  # the fastest stance foot: a full stride's stance >= two swings
    max_accel_m_s2: float = 0.05  # per axis: 0 -> the walk's 0.08 m/s in 1.6 s, about one stride
    max_yaw_accel_rad_s2: float = 0.2  # 0 -> 0.25 rad/s in 1.25 s
    timeout_s: float = 0.5  # no command for this long: the limiter ramps to a stop (teleop's rule)
    full_stride_speed_m_s: float = 0.08  # from this fastest-foot speed up, strides are gait.stance_length_m
    min_stride_fraction: float = 0.5  # below it strides shorten with the speed down to this fraction

    def __post_init__(self) -> None:
        for name in ("max_forward_m_s", "max_sideways_m_s", "max_foot_speed_m_s", "full_stride_speed_m_s"):
            value = getattr(self, name)
            _require(math.isfinite(value) and 0.0 < value <= 1.0,
                     f"command.{name} must be 0..1 m/s, got {value}")
        _require(math.isfinite(self.max_yaw_rate_rad_s) and 0.0 < self.max_yaw_rate_rad_s <= 2.0,
                 "command.max_yaw_rate_rad_s must be 0..2 rad/s")
        _require(math.isfinite(self.max_accel_m_s2) and 0.0 < self.max_accel_m_s2 <= 10.0,
                 "command.max_accel_m_s2 must be 0..10 m/s^2")
        _require(math.isfinite(self.max_yaw_accel_rad_s2) and 0.0 < self.max_yaw_accel_rad_s2 <= 20.0,
                 "command.max_yaw_accel_rad_s2 must be 0..20 rad/s^2")
        _require(math.isfinite(self.timeout_s) and 0.0 < self.timeout_s <= 60.0,
                 "command.timeout_s must be 0..60 s")
        _require(math.isfinite(self.min_stride_fraction) and 0.0 < self.min_stride_fraction <= 1.0,
                 "command.min_stride_fraction must be 0..1")


@dataclass(frozen=True)
class SteerConfig:
    """The steering scenarios' plans (`turn`, `square`, `terrain`; hlc/missions.py): how the plan
    turns its heading and position errors (from the HLC's estimate) into velocity commands."""

    walk_speed_m_s: float = 0.08  # a side's (and the terrain's) forward command: the walk's
    # the largest yaw rate a plan asks for: at 0.25 and 0.2 rad/s a right turn from standing
    # tripped the LLC's pot-jump check (the estimate on the first tripod jumped, and the yaw
    # damper on its rate jerked the legs); 0.15 did not
    turn_rate_rad_s: float = 0.15
    heading_gain_per_s: float = 1.5  # yaw rate = this x the heading error, clamped to turn_rate_rad_s
    position_gain_per_s: float = 1.0  # sideways speed = this x the cross-track error (and the slow-down)
    heading_tolerance_rad: float = 0.0175  # a turn is done within 1 deg of its heading (by the estimate)
    position_tolerance_m: float = 0.01  # a side is done within this of its corner's along-track distance
    settle_s: float = 2.0  # zero command after each turn: the gait stops, the body settles

    def __post_init__(self) -> None:
        for name in ("walk_speed_m_s", "turn_rate_rad_s", "heading_gain_per_s", "position_gain_per_s",
                     "heading_tolerance_rad", "position_tolerance_m"):
            value = getattr(self, name)
            _require(math.isfinite(value) and 0.0 < value <= 10.0, f"steer.{name} must be 0..10, got {value}")
        _require(math.isfinite(self.settle_s) and 0.0 <= self.settle_s <= 60.0,
                 "steer.settle_s must be 0..60 s")


@dataclass(frozen=True)
class TeleopConfig:
    """Teleoperation's keyboard (`hlc/teleop/`): its steps and its own maximum. How long a
    command holds (`hlc.command.timeout_s`, the contract's 0.5 s) and the clamping to what the
    gait can do are the velocity command's, for every source alike."""

    key_speed_step_m_s: float = 0.01  # one key press: this much more forward or sideways speed
    key_yaw_step_rad_s: float = 0.05  # one key press: this much more yaw rate
    key_max_speed_m_s: float = 0.10  # the keyboard stops adding beyond these
    key_max_yaw_rad_s: float = 0.50

    def __post_init__(self) -> None:
        for name, value, top in (("key_speed_step_m_s", self.key_speed_step_m_s, 1.0),
                                 ("key_max_speed_m_s", self.key_max_speed_m_s, 1.0),
                                 ("key_yaw_step_rad_s", self.key_yaw_step_rad_s, 2.0),
                                 ("key_max_yaw_rad_s", self.key_max_yaw_rad_s, 2.0)):
            _require(math.isfinite(value) and 0.0 < value <= top,
                     f"hlc.teleop.{name} must be above 0, at most {top:g}")
        _require(self.key_speed_step_m_s <= self.key_max_speed_m_s,
                 "hlc.teleop.key_speed_step_m_s must not exceed key_max_speed_m_s")
        _require(self.key_yaw_step_rad_s <= self.key_max_yaw_rad_s,
                 "hlc.teleop.key_yaw_step_rad_s must not exceed key_max_yaw_rad_s")


@dataclass(frozen=True)
class HlcConfig:
    """The HLC's controllers (one sub-section each)."""

    gait: GaitConfig = field(default_factory=GaitConfig)
    posture: PostureConfig = field(default_factory=PostureConfig)
    ik: IkConfig = field(default_factory=IkConfig)
    joints: JointGainsConfig = field(default_factory=JointGainsConfig)
    stand: StandConfig = field(default_factory=StandConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    airwalk: AirwalkConfig = field(default_factory=AirwalkConfig)
    command: CommandConfig = field(default_factory=CommandConfig)
    steer: SteerConfig = field(default_factory=SteerConfig)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)


@dataclass(frozen=True)
class Robot3Config:
    robot: RobotConfig = field(default_factory=RobotConfig)
    llc: LlcConfig = field(default_factory=LlcConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    valve_model: ValveModelConfig = field(default_factory=ValveModelConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    log: LogConfig = field(default_factory=LogConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    hlc: HlcConfig = field(default_factory=HlcConfig)
    hal: HalConfig = field(default_factory=HalConfig)

    def __post_init__(self) -> None:
        damping = self.hlc.airwalk.pneumatic_damping_n_m_s
        _require(len(damping) in (0, len(self.robot.joints)),
                 f"hlc.airwalk.pneumatic_damping_n_m_s has {len(damping)} values: give one per joint "
                 f"({len(self.robot.joints)}, config order) or none")
        # The simulated gages default to the robot's calibration: fill the unset sim keys in,
        # so everything reading `sim.sensors` sees the matrix the gages really have. (A later
        # dataclasses.replace of `robot.strain` alone does not reach them: load the config.)
        sensors = self.sim.sensors
        if sensors.strain_matrix and sensors.strain_full_scale_n:
            return
        strain = self.robot.strain
        filled = replace(sensors, strain_matrix=sensors.strain_matrix or strain.matrix,
                         strain_full_scale_n=sensors.strain_full_scale_n or strain.full_scale_n)
        object.__setattr__(self, "sim", replace(self.sim, sensors=filled))
