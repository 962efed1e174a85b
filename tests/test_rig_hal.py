"""The `rig` backend (sim_backend/rig_hal.py over rig_plant.py): its counts against a
plain per-tick reference of the Figure 37 rig, its statics and dynamics, determinism, the
HAL contract, and the lazy event schedule against reading every tick."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import Robot3Config, load_config
from hal import HalError, create_hal
from sim_backend.rig_hal import RigHal, traffic
from sim_backend.rig_plant import (
    _MAX_SCHEDULED,
    TABLE_TICKS,
    MassSpring,
    Transitions,
    natural_frequency_hz,
)
from sim_backend.valve import SteppedValve, ValveParams

CFG = load_config()
CHANNELS = CFG.robot.adc.channels
ALL = tuple(range(CHANNELS))
HALF_SPAN = ((1 << CFG.robot.adc.bits) - 1) / 2.0  # 2047.5 counts from mid-scale to either end


class Clock:
    def now_ns(self) -> int:
        return 0


def open_hal(cfg: Robot3Config = CFG) -> RigHal:
    hal = RigHal.from_config(cfg)
    hal.open(Clock())
    return hal


def read(hal: RigHal, tick: int, channels: Sequence[int] = ALL) -> list[int]:
    out = [-1] * hal.capabilities.analog_channels
    hal.read_channels(tick, channels, out)
    return out


def valve_bits(joint: int, ext: bool, flex: bool, cfg: Robot3Config = CFG) -> int:
    jc = cfg.robot.joints[joint]
    return (ext << jc.extensor_valve) | (flex << jc.flexor_valve)


def strain_channel(joint: int, cfg: Robot3Config = CFG) -> int | None:
    """The strain channel that reads this joint's rod force: a leg's channels go to its
    first three joints, in config order."""
    jc = cfg.robot.joints[joint]
    on_leg = [j.name for j in cfg.robot.joints if j.leg == jc.leg]
    index = on_leg.index(jc.name)
    return cfg.robot.leg(jc.leg).strain_channels[index] if index < 3 else None


# ---- the reference: rig_plant's docstring, stepped plainly -------------------------------
class ReferenceJoint:
    """One joint's rig in SI units, stepped a tick at a time: a SteppedValve per valve (8
    steps a tick) whose APT at the tick's midpoint is held over the tick (the documented
    quantisation), the chambers by their exact exponentials toward supply or 0, the mass
    m x'' + c x' + k x = p_ext A_ext - p_flex A_flex by RK4 at 1/8 tick."""

    SUB = 8

    def __init__(self, cfg: Robot3Config, joint: int) -> None:
        jc, b = cfg.robot.joints[joint], cfg.rig
        self.h = 1.0 / cfg.llc.tick_hz
        params = ValveParams.from_config(cfg.valve_model)
        self.valves = (SteppedValve(params), SteppedValve(params))
        self.areas = (jc.cylinder.extensor_area_m2, jc.cylinder.flexor_area_m2)
        self.b = b
        self.half_travel = b.travel_m / 2.0
        k = b.supply_pa * self.areas[0] / (b.full_force_deflection * self.half_travel)
        self.mass = MassSpring.design(b.cutoff_hz, b.damping_ratio, k)
        self.p = (0.0, 0.0)
        self.x = self.v = 0.0
        self.apt = (False, False)  # the APT held over the last tick stepped

    def force(self, p: Sequence[float]) -> float:
        return p[0] * self.areas[0] - p[1] * self.areas[1]

    def pot(self) -> float:  # counts, before rounding
        return HALF_SPAN * (1.0 + self.x / self.half_travel)

    def strain(self) -> float:
        return HALF_SPAN * (1.0 + self.force(self.p) / (self.b.supply_pa * self.areas[0]))

    def _apt(self, valve: SteppedValve, energized: bool) -> bool:
        dt = self.h / self.SUB
        mid = False
        for n in range(self.SUB):
            valve.step(energized, dt)
            if n == self.SUB // 2 - 1:
                mid = valve.is_open
        return mid

    def tick(self, ext: bool, flex: bool) -> None:
        apt = self.apt = (self._apt(self.valves[0], ext), self._apt(self.valves[1], flex))
        b, p0 = self.b, self.p
        rates = [b.inflate_rate if o else b.exhaust_rate for o in apt]
        targets = [b.supply_pa if o else 0.0 for o in apt]

        def pressures(s: float) -> tuple[float, float]:
            return (targets[0] + (p0[0] - targets[0]) * math.exp(-rates[0] * s),
                    targets[1] + (p0[1] - targets[1]) * math.exp(-rates[1] * s))

        m, c, k = self.mass.mass_kg, self.mass.damping_n_s_per_m, self.mass.stiffness_n_per_m

        def acc(s: float, x: float, v: float) -> float:
            return (self.force(pressures(s)) - c * v - k * x) / m

        x, v, dt = self.x, self.v, self.h / self.SUB
        for n in range(self.SUB):  # classical RK4 on (x, v)
            s = n * dt
            k1x, k1v = v, acc(s, x, v)
            k2x, k2v = v + dt / 2 * k1v, acc(s + dt / 2, x + dt / 2 * k1x, v + dt / 2 * k1v)
            k3x, k3v = v + dt / 2 * k2v, acc(s + dt / 2, x + dt / 2 * k2x, v + dt / 2 * k2v)
            k4x, k4v = v + dt * k3v, acc(s + dt, x + dt * k3x, v + dt * k3v)
            x += dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
            v += dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        self.x, self.v, self.p = x, v, pressures(self.h)


def pwm(tick: int, start: int, duty_ticks: int, period: int = 100) -> bool:
    return tick >= start and (tick - start) % period < duty_ticks


def driven_pattern(tick: int) -> tuple[bool, bool]:
    """(extensor, flexor) CPT of the compared joint: 60 % / 45 % PWM with the flexor's period
    offset by 20 ticks (both valves open at once for a while), then 95 % (energized again
    while still open) / 50 %, then 25 % (never opens) / 93 %."""
    if tick < 1200:
        return pwm(tick, 0, 60), pwm(tick, 20, 45)
    if tick < 1800:
        return pwm(tick, 1200, 95), pwm(tick, 1237, 50)
    return pwm(tick, 1800, 25), pwm(tick, 1837, 93)


@pytest.mark.parametrize("joint", [0, 12])  # a 3/4-inch L1 joint (strain 24), an L2 twin 1.5-inch (32)
def test_counts_match_a_plain_reference_of_the_rig(joint: int) -> None:
    ticks = 2400  # 300 ms
    hal = open_hal()
    ref = ReferenceJoint(CFG, joint)
    others = traffic(CFG)  # every other joint's valves switch too
    own = valve_bits(joint, True, True)
    pot_ch, strain_ch = CFG.robot.joints[joint].pot_channel, strain_channel(joint)
    assert strain_ch is not None
    pots: list[int] = []
    combos: set[tuple[bool, bool]] = set()
    worst = 0.0
    for k in range(ticks):
        ext, flex = driven_pattern(k)
        hal.write_outputs(k, (others[k % len(others)] & ~own) | valve_bits(joint, ext, flex))
        out = read(hal, k, (pot_ch, strain_ch))
        # The reference holds the same tick-midpoint APT, so both compute one trajectory; the
        # HAL rounds (int(v + 0.5)), hence |count - v| <= 0.5 plus the reference's integration
        # error (RK4 at 15.6 us on a 6.9 Hz mass and exact exponentials: ~1e-9 counts).
        for count, value in ((out[pot_ch], ref.pot()), (out[strain_ch], ref.strain())):
            worst = max(worst, abs(count - value))
        pots.append(out[pot_ch])
        truth = hal.plant.joints[joint].truth(k)
        combos.add((truth.ext_open, truth.flex_open))
        ref.tick(ext, flex)
    assert worst <= 0.5 + 1e-6
    assert max(pots) - min(pots) > 300  # the pattern really moves the mass
    assert len(combos) == 4  # and goes through every valve combination


# Off-grid delays (32.08 and 8.24 ticks): with the defaults a CPT pulse of exactly 32 ticks
# ends at the very instant the charge reaches the threshold, where the stepped reference's
# accumulated rounding, not the model, decides whether the valve opens.
OFF_GRID = load_config(None, ["valve_model.open_delay_cold_s=0.00401",
                              "valve_model.close_delay_full_s=0.00103"])
cpt_plans = st.lists(st.tuples(
    st.one_of(st.integers(1, 12), st.integers(1, 120)),  # ticks until the next CPT change
    st.booleans(), st.booleans()), min_size=1, max_size=40)


@settings(max_examples=20, deadline=None)
@given(cpt_plans)
def test_random_cpt_matches_the_reference_tick_by_tick(plan: list[tuple[int, bool, bool]]) -> None:
    joint = 12
    hal, ref = open_hal(OFF_GRID), ReferenceJoint(OFF_GRID, joint)
    pot_ch, strain_ch = CFG.robot.joints[joint].pot_channel, strain_channel(joint)
    assert strain_ch is not None
    k = 0
    for length, ext, flex in [*plan, (200, False, False)]:
        hal.write_outputs(k, valve_bits(joint, ext, flex))
        for _ in range(length):
            out = read(hal, k, (pot_ch, strain_ch))
            assert abs(out[pot_ch] - ref.pot()) <= 0.5 + 1e-6, k
            assert abs(out[strain_ch] - ref.strain()) <= 0.5 + 1e-6, k
            ref.tick(ext, flex)
            truth = hal.plant.joints[joint].truth(k)  # the APT the rig holds over tick k
            assert (truth.ext_open, truth.flex_open) == ref.apt, k
            k += 1


# ---- statics and dynamics ---------------------------------------------------------------
@pytest.mark.parametrize("joint", [0, 12, 18])
def test_one_sided_full_supply_holds_the_documented_deflection(joint: int) -> None:
    pot_ch, strain_ch = CFG.robot.joints[joint].pot_channel, strain_channel(joint)
    assert strain_ch is not None
    cylinder = CFG.robot.joints[joint].cylinder
    ratio = cylinder.flexor_area_m2 / cylinder.extensor_area_m2
    d = CFG.rig.full_force_deflection
    hal = open_hal()
    hal.write_outputs(0, valve_bits(joint, True, False))
    out = read(hal, 24_000)  # 3 s: the chamber and the ringing have long settled
    assert out[pot_ch] == 3071 == round(HALF_SPAN * (1 + d))  # 3/4 of the range with d = 0.5
    assert out[strain_ch] == 4095  # +full scale: supply on the extensor area
    hal.write_outputs(24_000, valve_bits(joint, False, True))
    out = read(hal, 48_000)
    assert abs(out[pot_ch] - HALF_SPAN * (1 - d * ratio)) <= 0.5 + 1e-9
    assert abs(out[strain_ch] - HALF_SPAN * (1 - ratio)) <= 0.5 + 1e-9
    hal.write_outputs(48_000, 0)
    out = read(hal, 72_000, (pot_ch, strain_ch))
    assert out[pot_ch] == out[strain_ch] == 2048  # back at rest, mid-scale


def test_a_step_of_supply_overshoots_less_than_a_force_step_and_stays_on_scale() -> None:
    hal = open_hal()
    hal.write_outputs(0, valve_bits(0, True, False))
    counts = [read(hal, k, (0, 24)) for k in range(4000)]
    pots = [c[0] for c in counts]
    peak = max(pots) - HALF_SPAN
    final = 3071 - HALF_SPAN
    # a force step at zeta 0.3 overshoots 37 %; the gradually filling chamber gives less
    assert math.exp(-math.pi * 0.3 / math.sqrt(1 - 0.09)) == pytest.approx(0.372, abs=0.001)
    assert final * 1.02 < peak < final * 1.372 and max(pots) < 4095
    # the chamber fills from the tick the valve opens (4 ms = 32 ticks): the rod force jumps
    assert [c[24] for c in counts[:33]] == [2048] * 33
    fill = 1 - math.exp(-CFG.rig.inflate_rate / CFG.llc.tick_hz)  # one tick of 50/(s + 50)
    assert abs(counts[33][24] - HALF_SPAN * (1 + fill)) <= 0.5 and counts[33][24] > 2055


def test_mass_design_golden_numbers_for_a_three_quarter_inch_bore() -> None:
    assert natural_frequency_hz(10.0, 0.3) == pytest.approx(6.88, abs=0.005)
    force = CFG.rig.supply_pa * CFG.robot.joints[0].cylinder.extensor_area_m2
    k = force / (CFG.rig.full_force_deflection * CFG.rig.travel_m / 2)
    ms = MassSpring.design(10.0, 0.3, k)
    assert force == pytest.approx(196, abs=0.6)
    assert k == pytest.approx(15.7e3, rel=0.003)
    assert ms.mass_kg == pytest.approx(8.4, abs=0.05)
    assert ms.natural_hz == pytest.approx(6.88, abs=0.005) and ms.damping_ratio == pytest.approx(0.3)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.1, 1000.0), st.floats(0.01, 0.95), st.floats(1.0, 1e6))
def test_designed_mass_has_its_minus_3_db_point_at_the_cutoff(fc: float, zeta: float, k: float) -> None:
    ms = MassSpring.design(fc, zeta, k)

    def gain(f: float) -> float:  # |X/F| relative to the DC gain 1/k
        w = 2 * math.pi * f
        return k / abs(complex(k - ms.mass_kg * w * w, ms.damping_n_s_per_m * w))

    assert gain(fc) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert gain(fc * 1.01) < 1 / math.sqrt(2) < gain(fc * 0.99)
    assert ms.natural_hz == pytest.approx(natural_frequency_hz(fc, zeta), rel=1e-9)
    assert ms.damping_ratio == pytest.approx(zeta, rel=1e-9)
    assert ms.stiffness_n_per_m == k


def test_transition_table_free_response_is_the_damped_oscillator() -> None:
    b, h = CFG.rig, 1.0 / CFG.llc.tick_hz
    table = Transitions.build(b, 0.9, CFG.llc.tick_hz)
    wn = 2 * math.pi * natural_frequency_hz(b.cutoff_hz, b.damping_ratio)
    wd = wn * math.sqrt(1 - b.damping_ratio**2)
    xi0 = table.to_modal[0] * 1.0  # x = 1, v = 0, chambers vented (combination 0)
    for n in (0, 1, 17, 100, TABLE_TICKS):
        t = n * h
        lam = table.rows[0][n][4]  # xi <- lam xi: the eigenvalue's exact n-tick factor
        decay = math.exp(-b.damping_ratio * wn * t)
        assert lam == pytest.approx(complex(decay * math.cos(wd * t), decay * math.sin(wd * t)), abs=1e-12)
        x = (lam * xi0).real
        expected = math.exp(-b.damping_ratio * wn * t) * (
            math.cos(wd * t) + b.damping_ratio * wn / wd * math.sin(wd * t))
        assert x == pytest.approx(expected, abs=1e-12)


def test_nominal_valve_delays_are_whole_ticks_on_the_rig() -> None:
    hal = open_hal()
    hal.write_outputs(0, valve_bits(0, True, False))
    joint = hal.plant.joints[0]
    assert not joint.truth(31).ext_open and joint.truth(32).ext_open  # 4 ms cold open
    hal.write_outputs(16_000, 0)  # after 2 s of charge the current is 1
    assert joint.truth(16_007).ext_open and not joint.truth(16_008).ext_open  # 1 ms close


def test_a_pulse_of_exactly_the_cold_open_delay_opens_the_valve_for_the_close_delay() -> None:
    # The knife edge: at tick 32 the current is exactly at the threshold, so by the model's
    # rule (open while i >= threshold) the valve opens and vents i = 0.7 in 5.6 ticks; one
    # tick less and it never opens. (The predicted scheme's 0 % pretension is this pulse.)
    for on_ticks, open_ticks in ((31, []), (32, [32, 33, 34, 35, 36, 37])):
        hal = open_hal()
        hal.write_outputs(0, valve_bits(0, True, False))
        hal.write_outputs(on_ticks, 0)
        joint = hal.plant.joints[0]
        assert [k for k in range(100) if joint.truth(k).ext_open] == open_ticks


def test_a_pulse_of_exactly_the_cold_open_delay_opens_whatever_the_delay() -> None:
    cfg = load_config(None, ["valve_model.open_delay_cold_s=0.0025"])  # 20 ticks
    hal = open_hal(cfg)
    hal.write_outputs(0, valve_bits(0, True, False))
    hal.write_outputs(20, 0)
    joint = hal.plant.joints[0]
    assert [k for k in range(100) if joint.truth(k).ext_open] == [20, 21, 22, 23, 24, 25]


# ---- determinism ------------------------------------------------------------------------
def run_traffic(hal: RigHal, cfg: Robot3Config, ticks: int) -> list[list[int]]:
    """Write `traffic` every tick and read every channel every tick."""
    masks = traffic(cfg)
    counts = []
    for k in range(ticks):
        hal.write_outputs(k, masks[k % len(masks)])
        counts.append(read(hal, k))
    return counts


def test_same_inputs_give_bit_identical_counts_with_noise_and_after_reopen() -> None:
    noisy = load_config(None, ["rig.noise_counts=2", "rig.seed=7"])
    first, second = open_hal(noisy), open_hal(noisy)
    a, b = run_traffic(first, noisy, 900), run_traffic(second, noisy, 900)
    assert a == b
    clean = run_traffic(open_hal(), CFG, 900)
    assert a != clean and max(abs(x - y) for ra, rc in zip(a, clean, strict=True)
                              for x, y in zip(ra, rc, strict=True)) <= 13  # 6 sigma + rounding
    first.close()
    first.open(Clock())
    assert first.tick == 0 and all(not j.ext_valve.energized for j in first.plant.joints)
    assert run_traffic(first, noisy, 900) == a  # the plant and the noise are back at tick 0
    other_seed = load_config(None, ["rig.noise_counts=2", "rig.seed=8"])
    assert run_traffic(open_hal(other_seed), other_seed, 900) != a


def test_reopen_puts_the_rig_back_at_rest() -> None:
    hal = open_hal()
    hal.write_outputs(0, (1 << CFG.robot.valves) - 1)
    assert read(hal, 3000) != read(open_hal(), 0)
    hal.close()
    hal.open(Clock())
    assert read(hal, 0) == [2048] * CHANNELS
    assert read(hal, 5000) == [2048] * CHANNELS  # nothing left scheduled from before


# ---- the HAL contract -------------------------------------------------------------------
def energized(hal: RigHal) -> list[bool]:
    return [v.energized for j in hal.plant.joints for v in (j.ext_valve, j.flex_valve)]


def test_open_is_safe_and_safe_state_and_close_de_energize() -> None:
    hal = open_hal()
    assert hal.is_open and hal.last_mask == 0 and not any(energized(hal))
    with pytest.raises(HalError, match="already open"):
        hal.open(Clock())
    hal.write_outputs(10, (1 << 60) - 1)  # bits beyond the valves are dropped
    assert hal.last_mask == (1 << CFG.robot.valves) - 1 and all(energized(hal))
    hal.safe_state()
    assert hal.last_mask == 0 and not any(energized(hal))
    hal.write_outputs(20, 0b1010)
    assert energized(hal)[:4] == [False, True, False, True]
    hal.close()
    assert not hal.is_open and not any(energized(hal))
    hal.close()  # twice is fine


def test_a_write_before_the_latest_tick_faults_into_the_safe_state() -> None:
    hal = open_hal()
    mask = valve_bits(0, True, False)
    hal.write_outputs(0, mask)
    hal.write_outputs(100, mask)
    with pytest.raises(HalError, match="rig: write at tick 50 after tick 100"):
        hal.write_outputs(50, mask | 1 << 9)
    assert hal.is_open and hal.last_mask == 0 and not any(energized(hal))
    # the safe state took effect at tick 100, the latest seen: i(100 ticks) = 0.993 closes
    # the extensor 7.9 ticks later, i.e. from tick 108
    joint = hal.plant.joints[0]
    assert joint.truth(107).ext_open and not joint.truth(108).ext_open
    hal.write_outputs(108, mask)  # and it keeps running from there


def test_a_write_before_a_read_of_the_same_joint_faults_too() -> None:
    hal = open_hal()
    read(hal, 200, (0,))
    with pytest.raises(HalError, match=r"write at tick 50 after tick 200"):
        hal.write_outputs(50, valve_bits(0, True, False))
    assert hal.last_mask == 0 and not any(energized(hal)) and hal.tick == 200


def test_a_write_before_the_latest_read_faults_whatever_it_touches() -> None:
    hal = open_hal()
    read(hal, 200, (0,))  # joint 0's pot; the HAL's own `tick` now says 200
    assert hal.tick == 200
    with pytest.raises(HalError):
        hal.write_outputs(50, valve_bits(5, True, False))  # only joint 5, never read
    hal.safe_state()
    with pytest.raises(HalError):
        hal.write_outputs(60, 0)  # the mask it already has


def test_channels_no_joint_uses_read_mid_scale_and_unwired_valves_do_nothing() -> None:
    cfg = load_config(None, ["robot.adc.channels=48", "robot.valves=50"])
    hal = open_hal(cfg)
    hal.write_outputs(0, (1 << 50) - 1)
    out = read(hal, 4000, range(48))
    assert out[42:] == [2048] * 6 and out[0] > 2100
    quiet = open_hal(cfg)
    quiet.write_outputs(0, 0b11 << 48)
    assert read(quiet, 4000, range(48)) == [2048] * 48


@pytest.mark.parametrize("overrides", [
    [],
    ["robot.joints.0.pot_channel=1", "robot.joints.1.pot_channel=0",
     "robot.legs.0.strain_channels=[26,25,24]"],
])
def test_channel_map_follows_the_config(overrides: list[str]) -> None:
    cfg = load_config(None, overrides)
    hal = open_hal(cfg)
    for joint in range(len(cfg.robot.joints)):
        hal.close()
        hal.open(Clock())
        hal.write_outputs(0, valve_bits(joint, True, False, cfg))
        out = read(hal, 16_000)
        moved = {ch for ch, count in enumerate(out) if count != 2048}
        strain = strain_channel(joint, cfg)
        expected = {cfg.robot.joints[joint].pot_channel} | ({strain} if strain is not None else set())
        assert moved == expected, cfg.robot.joints[joint].name
        assert out[cfg.robot.joints[joint].pot_channel] == 3071
    if overrides:
        assert strain_channel(0, cfg) == 26 and cfg.robot.joints[0].pot_channel == 1


def test_the_registry_builds_it_by_name() -> None:
    hal = create_hal("rig", CFG)
    assert isinstance(hal, RigHal) and hal.name == "rig" and not hal.is_open
    caps = hal.capabilities
    assert (caps.analog_channels, caps.adc_bits, caps.digital_outputs) == (42, 12, 48)
    assert caps.samples_all_channels_each_tick
    hal.open(Clock())
    assert hal.describe()["valve_threshold"] == 0.7
    assert hal.describe()["valve_tau_ms"] == pytest.approx(3.322, abs=0.001)


# ---- the lazy schedule against reading every tick -----------------------------------------
def test_lazy_reads_give_the_same_counts_as_reading_every_tick() -> None:
    masks = traffic(CFG)
    eager, lazy = open_hal(), open_hal()
    checkpoints = (3000, 5300, 6000)
    for k in range(6000 + 1):
        # traffic, with a gap of 1000 ticks without any read, then 1200 ticks of a constant
        # mask (no APT change at all: jumps longer than TABLE_TICKS are chained)
        mask = 0 if 4000 <= k < 5200 else masks[k % len(masks)]
        eager.write_outputs(k, mask)
        lazy.write_outputs(k, mask)
        expected = read(eager, k)
        if k == checkpoints[0]:  # joints nobody read yet were advanced when their schedule grew
            unread = lazy.plant.joints[1:]
            assert all(0 < j.t < k and len(j.changes) <= _MAX_SCHEDULED + 1 for j in unread)
        if k in checkpoints:
            assert read(lazy, k) == expected, k
        elif not 2000 <= k < 3000:  # otherwise the lazy HAL reads joint 0's pot only
            assert read(lazy, k, (0,))[0] == expected[0]
    assert min(6000 - 5300, 5200 - 4000) > TABLE_TICKS


WATCHED = (0, 1, 2, 3, 4, 24, 25, 26)  # L1's pots and strain gages
steps = st.lists(st.tuples(
    st.one_of(st.integers(0, 4), st.integers(0, 700)),  # ticks since the previous write
    st.integers(0, (1 << 10) - 1),  # the valves of joints 0..4 (L1)
    st.sets(st.sampled_from(WATCHED), max_size=3),  # what the lazy HAL reads at the write
), min_size=1, max_size=60)


@settings(max_examples=25, deadline=None)
@given(steps)
def test_lazy_and_eager_reads_agree_for_random_masks(plan: list[tuple[int, int, set[int]]]) -> None:
    eager, lazy = open_hal(), open_hal()
    tick, last_read = 0, -1
    for gap, mask, channels in [*plan, (300, -1, set(WATCHED))]:
        tick += gap
        for k in range(last_read + 1, tick):  # the eager HAL reads every tick, mask held
            read(eager, k, WATCHED)
        last_read = tick
        if mask >= 0:
            eager.write_outputs(tick, mask)
            lazy.write_outputs(tick, mask)
        expected = read(eager, tick, WATCHED)
        got = read(lazy, tick, sorted(channels))
        assert [got[ch] for ch in channels] == [expected[ch] for ch in channels], tick
