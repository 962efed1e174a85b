"""The robot's air system (sim_backend/pneumatics.py) and joint linkages (transmission.py):
pressure bounds, fill vs vent speed, force and torque, the valve timing carried through,
valve-to-valve variability, the passive options and determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from config.errors import ConfigError
from sim_backend.pneumatics import CRITICAL_RATIO, Pneumatics, orifice_flow, valve_factors

CFG = load_config()
PS = CFG.sim.pneumatics.supply_pa
J = len(CFG.robot.joints)
ZERO = np.zeros(J)
EXT = [j.extensor_valve for j in CFG.robot.joints]
FLEX = [j.flexor_valve for j in CFG.robot.joints]


def mid(pn: Pneumatics) -> np.ndarray:
    return pn.transmissions.mid_rad.copy()


def run(pn: Pneumatics, mask: int, until: int, q: np.ndarray, step: int = 8) -> None:
    pn.set_valves(pn.tick, mask)
    while pn.tick < until:
        pn.advance(min(pn.tick + step, until), q, ZERO)


def crossing_ms(pn: Pneumatics, chamber: int, level: float, rising: bool, limit_ms: int = 500) -> float:
    """ms from now until chamber's gauge pressure crosses `level` (fraction of supply)."""
    q, t0 = mid(pn), pn.tick
    for _ in range(limit_ms):
        pn.advance(pn.tick + 8, q, ZERO)
        p = pn.chamber_pressures_pa()[chamber] / PS
        if (p >= level) if rising else (p <= level):
            return (pn.tick - t0) / 8.0
    raise AssertionError("never crossed")


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(1, 60), st.integers(0, (1 << 48) - 1), st.floats(-1.0, 1.0)),
        min_size=1, max_size=40,
    )
)
def test_pressure_stays_within_zero_and_supply(steps: list[tuple[int, int, float]]) -> None:
    pn = Pneumatics.from_config(CFG)
    tr = pn.transmissions
    for gap, mask, s in steps:
        pn.set_valves(pn.tick, mask)
        q = tr.mid_rad + s * (tr.max_rad - tr.min_rad) * 0.6  # also beyond the range
        qd = np.full(J, 50.0 * s)
        pn.advance(pn.tick + gap, q, qd)
        p = pn.chamber_pressures_pa()
        assert np.all(p >= 0.0) and np.all(p <= PS)
        assert np.all(np.isfinite(pn.torques_nm()))


def test_inflate_faster_than_exhaust_and_near_figure_38() -> None:
    pn = Pneumatics.from_config(CFG)
    c = 1  # L1.bc_beta extensor: 1-1/16 in bore at mid-stroke, the calibration chamber
    pn.set_valves(0, 1 << EXT[1])
    fill = crossing_ms(pn, c, 1.0 - math.exp(-1.0), True) - 4.0  # minus the valve's open delay
    run(pn, 1 << EXT[1], pn.tick + 8 * 400, mid(pn))
    pn.set_valves(pn.tick, 0)
    vent = crossing_ms(pn, c, math.exp(-1.0), False) - 1.0  # minus the close delay
    assert fill < vent
    assert 17.0 <= fill <= 23.0  # Figure 38: 50/(s+50), 20 ms
    assert 28.0 <= vent <= 38.0  # Figure 38: 30/(s+30), 33 ms


def test_fill_speed_depends_on_volume() -> None:
    """Lesson 7.3.1: a chamber with the piston near its end (small volume) fills faster."""
    times = []
    for frac in (0.1, 0.9):
        pn = Pneumatics.from_config(CFG)
        tr = pn.transmissions
        q = tr.min_rad + frac * (tr.max_rad - tr.min_rad)
        pn.reset(q)
        pn.set_valves(0, 1 << EXT[1])
        t = 0
        while pn.chamber_pressures_pa()[1] < 0.5 * PS:
            t += 8
            pn.advance(t, q, ZERO)
        times.append(t)
    assert times[0] < 0.6 * times[1]


def test_held_open_reaches_supply_and_vented_reaches_zero() -> None:
    pn = Pneumatics.from_config(CFG)
    all_ext = sum(1 << v for v in EXT)
    run(pn, all_ext, 8 * 600, mid(pn))
    p = pn.joint_pressures_pa()
    assert np.allclose(p[:, 0], PS, rtol=1e-3)
    assert np.all(p[:, 1] < 1e-6)  # exactly atmosphere but for float rounding of m R T / V
    run(pn, 0, pn.tick + 8 * 800, mid(pn))
    assert np.all(pn.chamber_pressures_pa() < 1e-3 * PS)


def test_force_and_torque_at_known_states() -> None:
    pn = Pneumatics.from_config(CFG)
    q = mid(pn) + 0.1
    run(pn, sum(1 << v for v in EXT), 8 * 800, q)
    a_ext = np.array([j.cylinder.extensor_area_m2 for j in CFG.robot.joints])
    a_flex = np.array([j.cylinder.flexor_area_m2 for j in CFG.robot.joints])
    arm = pn.transmissions.moment_arm(q)
    assert np.allclose(pn.forces_n(), PS * a_ext, rtol=1e-3)
    assert np.allclose(pn.torques_nm(), pn.forces_n() * arm, rtol=1e-12)
    assert np.all(pn.torques_nm() > 0)
    # e.g. L1.bc_gamma, 3/4 in bore at 100 psig: 196.5 N
    assert pn.forces_n()[0] == pytest.approx(196.5, rel=2e-3)
    run(pn, sum(1 << v for v in FLEX), pn.tick + 8 * 1200, q)
    assert np.allclose(pn.forces_n(), -PS * a_flex, rtol=1e-3)
    assert np.all(pn.torques_nm() < 0)
    # both sides at supply: the net force is supply x rod area, extending
    run(pn, sum(1 << v for v in EXT + FLEX), pn.tick + 8 * 1200, q)
    assert np.allclose(pn.forces_n(), PS * (a_ext - a_flex), rtol=2e-3)


def test_transmission_geometry() -> None:
    tr = Pneumatics.from_config(CFG).transmissions
    margin = CFG.sim.pneumatics.stroke_margin
    x_lo = tr.piston_position(tr.min_rad)
    x_hi = tr.piston_position(tr.max_rad)
    assert np.allclose(x_lo, margin * tr.stroke_m)
    assert np.allclose(x_hi, (1.0 - margin) * tr.stroke_m)
    q = tr.min_rad + 0.37 * (tr.max_rad - tr.min_rad)
    h = 1e-6
    numeric = (tr.piston_position(q + h) - tr.piston_position(q - h)) / (2 * h)
    assert np.allclose(tr.moment_arm(q), numeric, rtol=1e-6)
    assert np.all(tr.moment_arm(q) > 0)
    assert np.all(tr.moment_arm(tr.mid_rad) >= tr.moment_arm(tr.min_rad))
    assert np.allclose(tr.piston_position(tr.max_rad + 1.0), x_hi)  # held at the limit


def test_valve_timing_holds_through_the_pneumatics() -> None:
    """4 ms (32 ticks) open delay from cold, 1 ms (8 ticks) close delay from full."""
    pn = Pneumatics.from_config(CFG)
    q, c = mid(pn), 1
    pn.set_valves(0, 1 << EXT[1])
    fractions = []
    for t in range(1, 41):
        pn.advance(t, q, ZERO)
        fractions.append(pn.open_fraction[c])
    assert fractions[:32] == [0.0] * 32 and fractions[32:] == [1.0] * 8
    assert pn.chamber_pressures_pa()[c] > 0.0
    run(pn, 1 << EXT[1], 8 * 100, q)  # fully charged
    pn.set_valves(800, 0)
    fractions = []
    for t in range(801, 821):
        pn.advance(t, q, ZERO)
        fractions.append(pn.open_fraction[c])
    assert fractions == [1.0] * 8 + [0.0] * 12
    # coarse steps count the same open time: 1 ms steps see 8 of 8, then 0 of 8 ticks
    pn2 = Pneumatics.from_config(CFG)
    pn2.set_valves(0, 1 << EXT[1])
    seen = []
    for t in range(8, 49, 8):
        pn2.advance(t, q, ZERO)
        seen.append(pn2.open_fraction[1] * 8)
    assert seen == [0, 0, 0, 0, 8, 8]


def test_short_pulse_never_opens() -> None:
    pn = Pneumatics.from_config(CFG)
    q = mid(pn)
    pn.set_valves(0, 1 << EXT[1])
    pn.set_valves(20, 0)  # 2.5 ms < the 4 ms open delay
    run(pn, 0, 8 * 50, q)
    assert pn.chamber_pressures_pa()[1] < 1e-6


def test_valve_variability_zero_gives_identical_valves() -> None:
    pn = Pneumatics.from_config(CFG)
    assert len(set(pn.valve_params)) == 1
    assert set(pn.delay_factor) == {1.0} and set(pn.gain_factor) == {1.0}


def test_valve_variability_spread_is_seeded_and_bounded() -> None:
    v = 0.4
    cfg = load_config(None, [f"sim.valve_variability={v}"])
    a, b = Pneumatics.from_config(cfg), Pneumatics.from_config(cfg)
    assert a.delay_factor == b.delay_factor and a.gain_factor == b.gain_factor
    for f in a.delay_factor + a.gain_factor:
        assert 1.0 - v <= f <= 1.0 + v
    assert len(set(a.delay_factor)) == 48 and len(set(a.gain_factor)) == 48
    other = Pneumatics.from_config(load_config(None, [f"sim.valve_variability={v}", "sim.pneumatics.seed=2"]))
    assert other.delay_factor != a.delay_factor
    # each valve's open delay from cold is its delay factor times 32 ticks
    nominal = load_config().valve_model.open_delay_cold_s * CFG.llc.tick_hz
    for k in (2, 17, 40):
        assert a.valve_params[k].time_to_open(0.0) == pytest.approx(nominal * a.delay_factor[k])
    assert a.inlet_cda[1] == pytest.approx(CFG.sim.pneumatics.inlet_cda_m2 * a.gain_factor[EXT[1]])
    # the full range stays valid (delays never reach zero)
    d, g = valve_factors(48, 1.0, 3)
    assert min(d) >= 0.05 and max(d) <= 2.0 and min(g) >= 0.0


def test_orifice_flow_choked_and_continuous() -> None:
    pu = np.array([7.9e5])
    choked = orifice_flow(1e-6, pu, pu * 0.3, 293.15)
    at_critical = orifice_flow(1e-6, pu, pu * CRITICAL_RATIO, 293.15)
    just_above = orifice_flow(1e-6, pu, pu * (CRITICAL_RATIO + 1e-6), 293.15)
    assert choked[0] == pytest.approx(at_critical[0])
    assert just_above[0] == pytest.approx(choked[0], rel=1e-4)
    assert orifice_flow(1e-6, pu, pu, 293.15)[0] == 0.0
    assert choked[0] == pytest.approx(1e-6 * 7.9e5 * 0.6847 / math.sqrt(287.05 * 293.15), rel=1e-3)


def test_damping_and_friction_options() -> None:
    cfg = load_config(None, ["sim.pneumatics.damping_n_m_s=2.0", "sim.pneumatics.friction_n=10.0"])
    pn = Pneumatics.from_config(cfg)
    q, qd = mid(pn), np.full(J, 0.5)
    tau = pn.advance(8, q, qd)  # chambers vented: only the passive terms
    arm = pn.transmissions.moment_arm(q)
    count = np.array([j.cylinder.count for j in CFG.robot.joints])
    expected = -2.0 * 0.5 - 10.0 * count * arm * math.tanh(0.5 / 0.01)
    assert np.allclose(tau, expected)
    assert np.all(np.abs(Pneumatics.from_config(CFG).advance(8, q, qd)) < 1e-9)  # off by default


def test_coactivation_adds_damping() -> None:
    """Section 7.1.1: both valves of a joint at the same duty damp an imposed oscillation."""
    def dissipated(duty_ticks: int) -> float:
        pn = Pneumatics.from_config(CFG)
        both = (1 << EXT[1]) | (1 << FLEX[1])
        work, q = 0.0, mid(pn)
        for t in range(0, 8 * 1500, 8):
            phase = t % 100
            pn.set_valves(t, both if phase < duty_ticks else 0)
            w = 2 * math.pi * 4.0
            q = mid(pn).copy()
            q[1] += 0.2 * math.sin(w * t / 8000)
            qd = np.zeros(J)
            qd[1] = 0.2 * w * math.cos(w * t / 8000)
            tau = pn.advance(t + 8, q, qd)
            if t >= 8 * 500:
                work -= tau[1] * qd[1] * 0.001  # energy taken out of the motion
        return work

    assert dissipated(60) > dissipated(0) + 1e-3


def test_deterministic() -> None:
    def trace() -> list[float]:
        pn = Pneumatics.from_config(load_config(None, ["sim.valve_variability=0.3"]))
        out: list[float] = []
        rng = np.random.default_rng(5)
        masks = rng.integers(0, 1 << 48, size=80, dtype=np.uint64)
        for i, m in enumerate(masks):
            pn.set_valves(i * 8, int(m))
            out += list(pn.advance(i * 8 + 8, mid(pn), ZERO))
        return out

    assert trace() == trace()


def test_edges_out_of_order_are_refused() -> None:
    pn = Pneumatics.from_config(CFG)
    pn.advance(16, mid(pn), ZERO)
    with pytest.raises(ValueError):
        pn.set_valves(8, 1)
    with pytest.raises(ValueError):
        pn.advance(8, mid(pn), ZERO)


def test_truth_accessors() -> None:
    pn = Pneumatics.from_config(CFG)
    pn.set_valves(0, 1 << 5)
    assert pn.valve_energized()[5] and not pn.valve_energized()[4]
    assert not pn.valve_open(31)[5] and pn.valve_open(32)[5]
    assert pn.valve_currents(32)[5] == pytest.approx(0.7)
    assert pn.joint_pressures_pa().shape == (J, 2)


@pytest.mark.parametrize(
    ("override", "reason"),
    [
        ("sim.pneumatics.substeps=0", "substeps must be 1..64"),
        ("sim.pneumatics.inlet_cda_m2=0", "inlet_cda_m2 must be in"),
        ("sim.pneumatics.stroke_margin=0.5", "stroke_margin must be in"),
        ("sim.pneumatics.nope=1", "unknown key"),
    ],
)
def test_config_validation(override: str, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        load_config(None, [override])


def test_figure_31_duty_behaviour_through_the_pneumatics() -> None:
    """At 80 Hz (100 ticks), 50 % opens at 0.32 and closes at 0.57 of the period; 98 % stays open."""
    def open_ticks(duty: int) -> list[float]:
        pn = Pneumatics.from_config(CFG)
        q, seen = mid(pn), []
        for t in range(0, 1000):
            pn.set_valves(t, (1 << EXT[1]) if t % 100 < duty else 0)
            pn.advance(t + 1, q, ZERO)
            if t >= 900:
                seen.append(pn.open_fraction[1])
        return seen

    half = open_ticks(50)
    assert half.index(1.0) == 32 and half[32:57] == [1.0] * 25 and half[57:] == [0.0] * 43
    assert open_ticks(98) == [1.0] * 100
