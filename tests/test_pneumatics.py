"""The robot's air system (sim_backend/pneumatics.py) and joint linkages (transmission.py):
pressure bounds, fill vs vent speed, force and torque, the valve timing carried through,
valve-to-valve variability, the passive options, determinism, and the supply network (droop
and cross-talk, seed 7.1.1) with the ideal network bit-identical to the model before it."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from config.errors import ConfigError
from sim_backend import air_kernels as kernels
from sim_backend.pneumatics import CRITICAL_RATIO, Pneumatics, branch_factors, orifice_flow, valve_factors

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
    off = load_config(None, ["sim.pneumatics.damping_n_m_s=0"])  # friction is off by default
    assert np.all(np.abs(Pneumatics.from_config(off).advance(8, q, qd)) < 1e-9)
    packaged = Pneumatics.from_config(CFG).advance(8, q, qd)  # the packaged robot's 0.3 N m s/rad
    assert np.allclose(packaged, -0.3 * 0.5)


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
    pn.advance(40, mid(pn), ZERO)
    row = np.zeros(2 * J + 3)  # into a view, as the truth row takes it
    pn.joint_pressures_pa(row[1:-2].reshape(-1, 2))
    assert np.array_equal(row[1:-2], pn.joint_pressures_pa().ravel()) and row[1:-2].any()


@pytest.mark.parametrize(
    ("override", "reason"),
    [
        ("sim.pneumatics.substeps=0", "substeps must be 1..64"),
        ("sim.pneumatics.inlet_cda_m2=0", "inlet_cda_m2 must be in"),
        ("sim.pneumatics.stroke_margin=0.5", "stroke_margin must be in"),
        ("sim.pneumatics.nope=1", "unknown key"),
        ("sim.pneumatics.supply_line_cda_m2=-1e-6", "supply_line_cda_m2 must be in"),
        ("sim.pneumatics.manifold_line_cda_m2=0.01", "manifold_line_cda_m2 must be in"),
        ("sim.pneumatics.main_manifold_volume_m3=1e-6", "main_manifold_volume_m3 must be"),
        ("sim.pneumatics.manifold_volume_m3=0", "manifold_volume_m3 must be"),
        ("sim.pneumatics.manifold_spread=1.5", "manifold_spread must be 0..1"),
        ("sim.pneumatics.manifold_spread=-0.1", "manifold_spread must be 0..1"),
        ("sim.pneumatics.manifold_line_cda_m2=5e-4", "too stiff to integrate"),  # into 40 cm^3
    ],
)
def test_config_validation(override: str, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        load_config(None, [override])


def test_config_validation_of_the_supply_line_stiffness() -> None:
    small = "sim.pneumatics.main_manifold_volume_m3=5e-5"
    with pytest.raises(ConfigError, match="too stiff to integrate"):
        load_config(None, ["sim.pneumatics.supply_line_cda_m2=6e-4", small])
    assert load_config(None, ["sim.pneumatics.supply_line_cda_m2=5e-4", small])  # at the bound
    with pytest.raises(ConfigError, match="too stiff to integrate"):  # the spread's widest branch counts
        load_config(None, ["sim.pneumatics.manifold_line_cda_m2=3e-4", "sim.pneumatics.manifold_spread=0.5"])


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


# ---- the supply network (seed 7.1.1: droop and cross-talk, the G matrix) --------------------------
MAIN = "sim.pneumatics.supply_line_cda_m2=2e-5"  # regulator -> main manifold
BRANCH = "sim.pneumatics.manifold_line_cda_m2=1e-5"  # main manifold -> each leg manifold
LEGS = [leg.name for leg in CFG.robot.legs]
LEG_VALVES = {
    name: [v for j in CFG.robot.joints if j.leg == name for v in (j.extensor_valve, j.flexor_valve)]
    for name in LEGS
}
PROBE = EXT[1]  # L1.bc_beta's extensor valve, chamber 1


def golden_trace(overrides: list[str]) -> np.ndarray:
    """Pressures, torques and open fractions after each of 300 advances: random masks at
    random ticks, steps of 0..16 ticks, every joint swinging (beyond its range too)."""
    pn = Pneumatics.from_config(load_config(None, ["sim.pneumatics.damping_n_m_s=0", *overrides]))
    tr = pn.transmissions
    rng = np.random.default_rng(11)
    out, t = [], 0
    for i in range(300):
        m = int(rng.integers(0, 1 << 48, dtype=np.uint64)) if i % 3 else pn.mask
        tt = t + int(rng.integers(0, 8))
        pn.set_valves(tt, m)
        s = np.sin(0.05 * i + np.arange(J))
        q = tr.mid_rad + 0.7 * s * (tr.max_rad - tr.min_rad)
        qd = 20.0 * np.cos(0.05 * i + np.arange(J))
        t = max(t + (8, 8, 8, 3, 1, 0, 16)[i % 7], tt)
        tau = pn.advance(t, q, qd)
        out.append(np.concatenate([pn.chamber_pressures_pa(), tau, pn.open_fraction]))
    return np.array(out)


# The model before the supply network and the table lookup rewrite, recorded with numpy 2.4 on
# x86-64 (first as SHA-256 digests of the whole trace, which the stored rows below matched bit for
# bit when they were written): the ideal network must be that model. The traces were recorded
# without passive damping, then the default; golden_trace turns it off.
REFERENCE = Path(__file__).with_name("data") / "pneumatics_reference.npz"
REFERENCE_ROWS = slice(9, None, 10)  # every tenth advance of the 300: 30 rows of 120 values
# float64 arithmetic differs between numpy builds and CPUs by a few ulp (SIMD transcendentals,
# summation order), and 300 advances of a damped, stable model do not amplify that past ~1e-12
# relative; any change of a coefficient, an area or the orifice law moves the trace by far more
# than 1e-9 (tested below)
REFERENCE_RTOL = 1e-9
REFERENCE_ATOL = 1e-9  # Pa, N m and open fraction alike: only where the value is ~0
GOLDEN = [
    [],
    ["sim.pneumatics.substeps=1"],
    ["sim.valve_variability=0.3", "sim.pneumatics.seed=4"],
    ["sim.pneumatics.damping_n_m_s=1.5", "sim.pneumatics.friction_n=5.0", "sim.pneumatics.substeps=3"],
]


def reference_trace(case: int) -> np.ndarray:
    with np.load(REFERENCE) as ref:
        assert json.loads(str(ref["overrides"]))[case] == GOLDEN[case], "the stored cases moved"
        return np.asarray(ref[f"trace{case}"])


def write_reference() -> None:
    """Record the reference rows from the model as it is now: only when the physics changes on
    purpose (say why in the commit). `python -m tests.test_pneumatics --write-reference`."""
    REFERENCE.parent.mkdir(exist_ok=True)
    traces = {f"trace{i}": golden_trace(ov)[REFERENCE_ROWS] for i, ov in enumerate(GOLDEN)}
    np.savez_compressed(REFERENCE, overrides=json.dumps(GOLDEN), **traces)


@pytest.mark.parametrize("case", range(len(GOLDEN)))
def test_ideal_network_is_the_model_before_it(case: int) -> None:
    ref = reference_trace(case)
    # the spread and the volumes do nothing while both lines are ideal
    extra = ["sim.pneumatics.manifold_spread=0.7", "sim.pneumatics.manifold_volume_m3=1e-5"]
    for ov in (GOLDEN[case], GOLDEN[case] + extra):
        got = golden_trace(ov)[REFERENCE_ROWS]
        np.testing.assert_allclose(got, ref, rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL, err_msg=str(ov))


def test_the_reference_tolerance_sees_a_small_change_of_the_physics() -> None:
    """A 0.1 % larger valve conductance (valve_variability spreads it; seed 4 at 0.001) moves the
    trace past the tolerance: the comparison can fail."""
    got = golden_trace(["sim.valve_variability=0.001", "sim.pneumatics.seed=4"])[REFERENCE_ROWS]
    assert not np.allclose(got, reference_trace(0), rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL)


FUSED_CASES = [[], ["sim.pneumatics.substeps=1", "sim.pneumatics.damping_n_m_s=0"],
               ["sim.valve_variability=0.3", "sim.pneumatics.substeps=3"]]
FUSED_PLANTS = [Pneumatics.from_config(load_config(None, ov)) for ov in FUSED_CASES]


class KernelsOneByOne:
    """`Pneumatics` as the code was before the one compiled call of `advance` (`advance_air`)
    and the queue of valve edges: its own copy of the valve and chamber state, each valve edge
    applied by a call of its own when set, and each `advance` the kernels one by one (a second
    volume array, the linkage through `Transmissions.geometry`). The reference of the test
    below, sharing only the per-stage kernels."""

    def __init__(self, pn: Pneumatics) -> None:
        self.pn = pn
        self.tick, self.mask = pn.tick, pn.mask
        self.valves, self.chamber = pn._valve_state.copy(), pn._chamber.copy()

    def set_valves(self, tick: int, mask: int) -> None:
        changed = (mask ^ self.mask) & ((1 << self.pn.n_valves) - 1)
        if changed:
            self.mask = mask
            kernels.valve_edges(tick, mask, changed, self.pn._chamber_of, self.valves,
                                self.pn._valve_constants, self.chamber)

    def advance(self, to_tick: int, q: np.ndarray, qd: np.ndarray) -> dict[str, np.ndarray]:
        pn, ch = self.pn, self.chamber
        span = to_tick - self.tick
        x, arm = pn.transmissions.geometry(q)
        p, f = ch[kernels.C_P], ch[kernels.C_OPEN_FRACTION]
        old, volume = ch[kernels.C_VOLUME].copy(), np.empty(ch.shape[1])
        kernels.chamber_volumes(x, pn._vol_x, pn._vol_0, volume)
        kernels.compress(p, old, volume, pn.p_atm, pn.p_supply)
        ch[kernels.C_VOLUME] = volume
        if span > 0:
            kernels.open_fractions(span, float(to_tick), ch[kernels.C_OPEN_AT_EDGE],
                                   ch[kernels.C_CHANGE_TICK], ch[kernels.C_ACC_OPEN],
                                   ch[kernels.C_ACC_FROM], f)
            kernels.integrate_direct(p, f, volume, span * pn.tick_s / pn.substeps * pn.rt,
                                     pn.substeps, pn._c_in, pn._c_out, pn.p_atm, pn.p_supply,
                                     pn._psi_rows, pn._psi_scale, pn._psi_flat)
        force, torque = np.empty(J), np.empty(J)
        kernels.damped_joint_torques(p, pn.a_ext, pn.a_flex, pn._force_atm, arm, pn.damping, qd,
                                     force, torque)
        self.tick = to_tick
        return {"x": x, "arm": arm, "force": force, "torque": torque}


@settings(max_examples=60, deadline=None)
@given(st.integers(0, len(FUSED_CASES) - 1), st.integers(0, 2**32 - 1),
       st.lists(st.tuples(st.integers(0, 12), st.integers(0, 12), st.booleans()), min_size=1,
                max_size=12))
def test_one_compiled_advance_is_the_kernels_one_by_one(case: int, seed: int,
                                                        steps: list[tuple[int, int, bool]]) -> None:
    """`set_valves` (queued) and `advance_air` (one call) against the kernels they replace
    (`KernelsOneByOne`), to the bit, from random states: random masks at random ticks, none to
    more edges than the queue holds between advances, steps of 0..12 ticks, joints anywhere
    (beyond their range too) at any speed. Every row of the valve and chamber state compared
    after each advance, and the valves' truth accessors (which apply the queue) on the way."""
    pn = FUSED_PLANTS[case]
    tr = pn.transmissions
    rng = np.random.default_rng(seed)
    pn.reset(tr.min_rad + rng.uniform(-0.2, 1.2, J) * (tr.max_rad - tr.min_rad))
    pn.p[:] = pn.p_atm + rng.uniform(0.0, 1.0, pn.p.shape) * (pn.p_supply - pn.p_atm)
    ref = KernelsOneByOne(pn)
    for edge_in, span, moved in steps:
        tick = pn.tick
        for _ in range(int(rng.choice([0, 1, 2, 3, 70]))):  # edges queued (70: past the queue)
            tick += int(rng.integers(0, edge_in + 1))
            mask = int(rng.integers(0, 1 << 48, dtype=np.uint64))
            pn.set_valves(tick, mask)
            ref.set_valves(tick, mask)
        if moved and rng.random() < 0.2:  # a read applies the queue before the advance
            assert pn.valve_energized() == [bool(e) for e in ref.valves[kernels.ENERGIZED]]
        to_tick = max(pn.tick + span, tick)
        q = tr.min_rad + rng.uniform(-0.2, 1.2, J) * (tr.max_rad - tr.min_rad) if moved else tr.mid_rad
        qd = rng.normal(0.0, 10.0, J)
        want = ref.advance(to_tick, q, qd)
        torque = pn.advance(to_tick, q, qd)
        got = {"x": pn._x, "arm": pn._arm, "force": pn.force, "torque": torque}
        for name, value in want.items():
            assert np.array_equal(got[name], value), name
        assert np.array_equal(pn._chamber, ref.chamber)
        assert np.array_equal(pn._valve_state, ref.valves)


def test_psi_lookup_is_np_interp_to_the_bit() -> None:
    """The direct-index table lookup of `advance` equals np.interp on psi's table, also on
    and one ulp either side of grid points (random ones and those around the end of the
    choked plateau, whose rows the lookup does not read), at 0, 1 and above 1."""
    pn = Pneumatics.from_config(CFG)
    grid = pn._psi_x
    rng = np.random.default_rng(3)
    assert 0.5 < grid[pn._psi_flat] <= CRITICAL_RATIO + 1.0 / (grid.size - 1)
    on = np.concatenate([grid[rng.integers(0, grid.size, 15)], grid[pn._psi_flat - 2:pn._psi_flat + 3]])
    pr = np.concatenate([rng.random(40), on, np.nextafter(on, 0.0), np.nextafter(on, 2.0),
                         [0.0, 1.0, np.nextafter(1.0, 2.0), 1.5, CRITICAL_RATIO]])
    k = pn._pr.size
    pn._pr[:] = np.resize(pr, k)
    got = pn._psi_lookup(k).copy()
    assert np.array_equal(got, np.interp(pn._pr, grid, pn._psi_y))
    got = np.empty_like(pr)
    kernels.psi_lookup(pr, got, pn._psi_rows, pn._psi_scale, pn._psi_flat)
    assert np.array_equal(got, np.interp(pr, grid, pn._psi_y))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.sampled_from([0.0, 0.3]))
def test_integration_is_the_substep_formula_written_out(seed: int, substeps: int,
                                                        variability: float) -> None:
    """`integrate_direct` (compiled, the lookups of a valve open or shut the whole step skipped)
    against each chamber's substeps written out in Python floats with np.interp's psi, to the
    bit: open fractions of exactly 0 and 1 (most steps) and in between, any pressure."""
    pn = FUSED_PLANTS[2] if variability else FUSED_PLANTS[0]
    rng = np.random.default_rng(seed)
    n = pn.p.size
    p0 = pn.p_atm + rng.uniform(0.0, 1.0, n) * (pn.p_supply - pn.p_atm)
    p0[:4] = (pn.p_atm, pn.p_supply, pn.p_atm, pn.p_supply)  # at the bounds
    f = rng.choice([0.0, 1.0, 0.125, 0.5, 0.875, 1 / 3], n)
    volume = rng.uniform(2e-6, 5e-5, n)
    g_scale = rng.uniform(1, 16) * pn.tick_s / substeps * pn.rt
    got = p0.copy()
    kernels.integrate_direct(got, f, volume, g_scale, substeps, pn._c_in, pn._c_out, pn.p_atm,
                             pn.p_supply, pn._psi_rows, pn._psi_scale, pn._psi_flat)

    def psi(pr: float) -> float:
        return float(np.interp(pr, pn._psi_x, pn._psi_y))

    for i in range(n):
        g = g_scale / float(volume[i])
        a_in = float(f[i]) * g * float(pn._c_in[i])
        a_out = (float(f[i]) - 1.0) * g * float(pn._c_out[i])
        pi = float(p0[i])
        for _ in range(substeps):
            dp_in = a_in * psi(pi * (1.0 / pn.p_supply))
            dp_out = a_out * psi(pn.p_atm / pi) * pi
            pi = min(max(pi + (dp_in + dp_out), pn.p_atm), pn.p_supply)
        assert got[i] == pi, (i, f[i])


def network(*overrides: str) -> Pneumatics:
    return Pneumatics.from_config(load_config(None, list(overrides)))


def fill_ms(pn: Pneumatics, mask: int) -> float:
    """ms from opening `mask` until the probe's chamber reaches 63 % of supply."""
    pn.set_valves(0, mask)
    return crossing_ms(pn, 1, 1.0 - math.exp(-1.0), True)


def pwm_pressure(pn: Pneumatics, valves: list[int], duty: int = 50) -> float:
    """Mean gauge pressure (fraction of supply) of the probe's chamber over the last 10 of 40
    PWM periods (80 Hz) with `valves` all at `duty` %, in phase."""
    mask, q, seen = sum(1 << v for v in valves), mid(pn), []
    for t in range(0, 4000, 8):
        for k in range(t, t + 8):
            pn.set_valves(k, mask if k % 100 < duty else 0)
        pn.advance(t + 8, q, ZERO)
        if t >= 3000:
            seen.append(pn.chamber_pressures_pa()[1] / PS)
    return float(np.mean(seen))


def test_supply_droop_slows_and_lowers_a_valve_when_all_draw() -> None:
    everything = (1 << 48) - 1
    alone, crowd = fill_ms(network(MAIN), 1 << PROBE), fill_ms(network(MAIN), everything)
    assert crowd > 2.0 * alone  # the regulator line cannot feed 48 valves at once
    ideal = fill_ms(network(), 1 << PROBE)
    assert ideal <= alone <= ideal + 1.0  # one valve barely notices it
    assert fill_ms(network(), everything) == ideal  # off: no effect at all
    # steady PWM: the valve's mean pressure (its force) falls when all 48 consume air
    assert pwm_pressure(network(MAIN), list(range(48))) < 0.8 * pwm_pressure(network(MAIN), [PROBE])
    assert pwm_pressure(network(), list(range(48))) == pwm_pressure(network(), [PROBE])
    # the main manifold is where it droops; held open, everything reaches supply again
    pn = network(MAIN)
    run(pn, everything, 8 * 60, mid(pn))
    assert pn.manifold_pressures_pa()[0] < 0.8 * PS
    run(pn, everything, 8 * 2000, mid(pn))
    assert np.allclose(pn.manifold_pressures_pa(), PS, rtol=1e-3)
    assert np.allclose(pn.chamber_pressures_pa(), PS, rtol=1e-3)


def g_column(pn_of: object, others: list[int]) -> float:
    """G[probe, probe] response to `others` at the same duty: probe's mean pressure with them
    over its pressure alone (1 = no cross-talk)."""
    make = pn_of  # a callable returning a fresh Pneumatics
    assert callable(make)
    return pwm_pressure(make(), [PROBE, *others]) / pwm_pressure(make(), [PROBE])


def test_cross_talk_within_a_leg_not_across_legs() -> None:
    """Seed 7.1.1: G F_D = F_A. With only the branch lines on, G is block diagonal by leg:
    the probe's own leg (L1) takes air from it, another leg (R1, L3) does not."""
    same = [v for v in LEG_VALVES["L1"] if v != PROBE]
    r1 = LEG_VALVES["R1"][: len(same)]
    l3 = LEG_VALVES["L3"]
    g_same = g_column(lambda: network(BRANCH), same)
    g_r1 = g_column(lambda: network(BRANCH), r1)
    g_l3 = g_column(lambda: network(BRANCH), l3)
    assert g_same < 0.92
    assert g_r1 == pytest.approx(1.0, abs=1e-9) and g_l3 == pytest.approx(1.0, abs=1e-9)
    # a few neighbours in the leg take less than all of them
    assert g_same < g_column(lambda: network(BRANCH), same[:3]) < 1.0
    # with the main line on as well, other legs take a little (through the main manifold),
    # still far less than the same number of valves in the probe's leg
    g_same_m = g_column(lambda: network(MAIN, BRANCH), same)
    g_r1_m = g_column(lambda: network(MAIN, BRANCH), r1)
    assert g_same_m < g_r1_m < 1.0
    assert 1.0 - g_r1_m < 0.5 * (1.0 - g_same_m)
    # ideal network: G is the identity
    assert g_column(network, same) == 1.0 and g_column(network, r1) == 1.0
    # the probe's leg manifold is the one that sags
    pn = network(BRANCH)
    pwm_pressure(pn, [PROBE, *same])
    p = pn.manifold_pressures_pa()
    assert p[0] == PS and p[1] < p[2] == PS  # main ideal; L1 below; R1 untouched


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(1, 60), st.integers(0, (1 << 48) - 1), st.floats(-1.0, 1.0)),
        min_size=1, max_size=30,
    ),
    st.sampled_from([
        [MAIN, BRANCH, "sim.pneumatics.manifold_spread=0.5"],
        [MAIN], [BRANCH],
        # stiff: small nodes behind big lines (the network sub-steps itself)
        ["sim.pneumatics.supply_line_cda_m2=5e-4", "sim.pneumatics.main_manifold_volume_m3=5e-5",
         "sim.pneumatics.manifold_line_cda_m2=5e-5", "sim.pneumatics.manifold_volume_m3=5e-6",
         "sim.valve_variability=0.5", "sim.pneumatics.substeps=1"],
    ]),
)
def test_network_pressures_stay_within_zero_and_supply(
    steps: list[tuple[int, int, float]], overrides: list[str]
) -> None:
    pn = network(*overrides)
    tr = pn.transmissions
    for gap, mask, s in steps:
        pn.set_valves(pn.tick, mask)
        q = tr.mid_rad + s * (tr.max_rad - tr.min_rad) * 0.6
        pn.advance(pn.tick + gap, q, np.full(J, 50.0 * s))
        for p in (pn.chamber_pressures_pa(), pn.manifold_pressures_pa()):
            assert np.all(p >= 0.0) and np.all(p <= PS)
        assert np.all(np.isfinite(pn.torques_nm()))


STIFF = ["sim.pneumatics.supply_line_cda_m2=5e-4", "sim.pneumatics.main_manifold_volume_m3=5e-5",
         "sim.pneumatics.manifold_line_cda_m2=5e-5", "sim.pneumatics.manifold_volume_m3=5e-6"]


@pytest.mark.parametrize(("overrides", "swing"), [([MAIN, BRANCH], 0.05), (STIFF, 0.005)])
def test_network_integration_is_stable_at_two_substeps(overrides: list[str], swing: float) -> None:
    """Against 64 substeps, under 48 valves at 80 Hz PWM, 2 substeps stay within 2 % of
    supply, nodes and chambers, also for 5 cm^3 leg manifolds behind big lines (which the
    network sub-steps itself: at 2 steps per ms their pressure would chatter by 40 %)."""

    def trace(substeps: int) -> np.ndarray:
        pn = network(*overrides, f"sim.pneumatics.substeps={substeps}")
        q, out = mid(pn), []
        duty = [(k * 37) % 90 + 5 for k in range(48)]
        for t in range(0, 8 * 400, 8):
            for k in range(t, t + 8):
                pn.set_valves(k, sum(1 << v for v in range(48) if (k + 13 * v) % 100 < duty[v]))
            pn.advance(t + 8, q, ZERO)
            if t >= 8 * 200:
                out.append(np.concatenate([pn.chamber_pressures_pa(), pn.manifold_pressures_pa()]))
        return np.array(out) / PS

    ref, two = trace(64), trace(2)
    assert np.max(np.abs(two - ref)) < 0.02
    assert np.ptp(ref[:, 48:]) > swing  # the nodes do swing


def test_manifold_spread_is_seeded() -> None:
    s = 0.4
    a = network(BRANCH, f"sim.pneumatics.manifold_spread={s}")
    b = network(BRANCH, f"sim.pneumatics.manifold_spread={s}")
    c = network(BRANCH, f"sim.pneumatics.manifold_spread={s}", "sim.pneumatics.seed=2")
    assert a.branch_factor == b.branch_factor and a.branch_factor != c.branch_factor
    assert len(set(a.branch_factor)) == len(LEGS)
    assert all(1.0 - s <= f <= 1.0 + s for f in a.branch_factor)
    assert np.allclose(a.branch_cda, 1e-5 * np.array(a.branch_factor))
    assert branch_factors(6, 0.0, 9) == [1.0] * 6 and network(BRANCH).branch_factor == [1.0] * 6
    assert min(branch_factors(200, 1.0, 3)) >= 0.05  # no leg is ever cut off
    # not the valve factors' stream: the same seed draws differently
    assert branch_factors(6, 0.4, 1) != valve_factors(6, 0.4, 1)[0][:6]

    def trace(pn: Pneumatics) -> list[float]:
        rng = np.random.default_rng(5)
        out: list[float] = []
        for i, m in enumerate(rng.integers(0, 1 << 48, size=60, dtype=np.uint64)):
            pn.set_valves(i * 8, int(m))
            pn.advance(i * 8 + 8, mid(pn), ZERO)
            out += list(pn.manifold_pressures_pa())
        return out

    ta = trace(a)
    assert ta == trace(b) and ta != trace(c)
    # spread 0: every branch the same, so legs with the same valves draw the same
    pn = network(BRANCH)
    pwm_pressure(pn, LEG_VALVES["L1"] + LEG_VALVES["R1"])
    p = pn.manifold_pressures_pa()
    assert p[1] == p[2] < PS


def test_manifold_accessor_and_reset() -> None:
    pn = network()
    assert np.array_equal(pn.manifold_pressures_pa(), np.full(1 + len(LEGS), PS))
    pn = network(MAIN, BRANCH)
    run(pn, (1 << 48) - 1, 8 * 20, mid(pn))
    assert np.all(pn.manifold_pressures_pa() < PS)
    pn.reset()
    assert np.array_equal(pn.manifold_pressures_pa(), np.full(1 + len(LEGS), PS))
    assert np.all(pn.chamber_pressures_pa() == 0.0)


if __name__ == "__main__" and sys.argv[1:] == ["--write-reference"]:
    write_reference()
