"""The simulated pots and strain gages through the 12-bit ADC (sim_backend/sensors.py): range
mapping, clipping, seeded noise, offsets, the low-pass filter, each fault, the calibration
round trip and the config checks."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from config.errors import ConfigError
from config.schema import SensorFaultConfig
from sim_backend.sensors import _POT, _STRAIN, Sensors

# The mappings below are written for pots spanning exactly the joint range (0 and full scale at
# its stops); tests/test_pot_margin.py covers the packaged robot's margin beyond them.
PLAIN_POTS = "robot.adc.pot_margin_rad=0"
CFG = load_config(None, [PLAIN_POTS])
JOINTS = CFG.robot.joints
LO = np.array([j.min_rad for j in JOINTS])
HI = np.array([j.max_rad for j in JOINTS])
NO_FORCE = np.zeros((6, 3))
FULL = CFG.robot.adc.max_count


def sensors(*overrides: str) -> Sensors:
    return Sensors.from_config(load_config(None, [PLAIN_POTS, *overrides]))


def test_pot_range_mapping_and_clipping() -> None:
    s = Sensors.from_config(CFG)
    for j, joint in enumerate(JOINTS):
        ch = joint.pot_channel
        assert s.sample(0, ch, LO, NO_FORCE) == 0
        assert s.sample(0, ch, HI, NO_FORCE) == FULL
        assert s.sample(0, ch, (LO + HI) / 2, NO_FORCE) == 2048  # 2047.5 rounds up
        q = LO + 0.25 * (HI - LO)
        assert s.sample(0, ch, q, NO_FORCE) == round(0.25 * FULL)
        assert s.sample(0, ch, LO - 1.0, NO_FORCE) == 0  # clipped
        assert s.sample(0, ch, HI + 1.0, NO_FORCE) == FULL
        assert j == s.index[ch]


def test_strain_channels_read_mid_scale_unloaded_and_follow_the_matrix() -> None:
    s = Sensors.from_config(CFG)
    q = (LO + HI) / 2
    for leg in CFG.robot.legs:
        for ch in leg.strain_channels:
            assert s.sample(0, ch, q, NO_FORCE) == 2048
    forces = np.zeros((6, 3))
    forces[2] = (0.0, 0.0, 200.0)  # L2, straight down at full scale: IPF reads +1.0 x half scale
    ipf, ipt, opt = CFG.robot.legs[2].strain_channels
    assert s.sample(0, ipf, q, forces) == round(2047.5 + 2047.5 * 1.00)
    assert s.sample(0, ipt, q, forces) == round(2047.5 + 2047.5 * 0.45)
    assert s.sample(0, opt, q, forces) == round(2047.5 + 2047.5 * 0.15)
    forces[2] = (0.0, 0.0, -1000.0)
    assert s.sample(0, ipf, q, forces) == 0  # clipped


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-150.0, 150.0), min_size=3, max_size=3), st.integers(0, 5))
def test_calibration_round_trip_within_quantisation(force: list[float], leg: int) -> None:
    s = Sensors.from_config(CFG)
    forces = np.zeros((6, 3))
    forces[leg] = force
    channels = CFG.robot.legs[leg].strain_channels
    counts = [s.sample(0, ch, np.zeros(24), forces) for ch in channels]
    recovered = s.foot_force_from_strain(leg, counts)
    bound = 0.5 * np.abs(s.inverse).sum(axis=1)  # half a count on each gage, worst case
    assert np.all(np.abs(recovered - np.array(force)) <= bound + 1e-9)
    assert np.allclose(s.foot_force_from_strain(leg, s.strain_counts_exact(np.array(force))), force)


def test_noise_is_seeded_deterministic_and_per_channel() -> None:
    q = (LO + HI) / 2

    def readings(s: Sensors, ch: int, n: int = 400) -> list[int]:
        return [s.sample(t, ch, q, NO_FORCE) for t in range(n)]

    a = readings(sensors("sim.sensors.noise_counts=3"), 0)
    b = readings(sensors("sim.sensors.noise_counts=3"), 0)
    c = readings(sensors("sim.sensors.noise_counts=3", "sim.sensors.seed=9"), 0)
    assert a == b and a != c
    assert 2.0 < float(np.std(a)) < 4.0 and abs(float(np.mean(a)) - 2047.5) < 1.0
    # reading other channels in between does not change channel 0's noise
    s = sensors("sim.sensors.noise_counts=3")
    interleaved = []
    for t in range(400):
        s.sample(t, 30, q, NO_FORCE)
        interleaved.append(s.sample(t, 0, q, NO_FORCE))
    assert interleaved == a
    s.reset()
    assert readings(s, 0) == a
    assert len(set(readings(Sensors.from_config(CFG), 0))) == 1  # no noise by default


def test_offsets() -> None:
    s = sensors("sim.sensors.pot_offset_counts=10", "sim.sensors.strain_offset_counts=-7")
    assert s.sample(0, 0, LO, NO_FORCE) == 10
    assert s.sample(0, 24, LO, NO_FORCE) == 2048 - 7


def test_low_pass_step_response_time_constant() -> None:
    tau_s = 0.005
    s = sensors(f"sim.sensors.lpf_time_constant_s={tau_s}")
    tick_hz = CFG.llc.tick_hz
    assert s.sample(0, 0, LO, NO_FORCE) == 0  # the filter starts settled at its input
    readings = [s.sample(t, 0, HI, NO_FORCE) for t in range(2, 2000, 2)]  # step at tick 0
    first = next(i for i, c in enumerate(readings) if c >= (1 - math.exp(-1)) * FULL)
    t63 = (2 + 2 * first) / tick_hz
    assert t63 == pytest.approx(tau_s, abs=2.5 / tick_hz)
    assert readings[-1] == FULL
    # the same step sampled at a different rate follows the same exponential
    s2 = sensors(f"sim.sensors.lpf_time_constant_s={tau_s}")
    s2.sample(0, 0, LO, NO_FORCE)
    expected = FULL * (1 - math.exp(-40 / (tau_s * tick_hz)))
    assert s2.sample(40, 0, HI, NO_FORCE) == round(expected)
    with pytest.raises(ValueError, match="before tick"):
        s2.sample(39, 0, HI, NO_FORCE)


def test_slipping_pot() -> None:
    s = sensors('sim.sensors.faults=[{channel = 3, kind = "slip", time_s = 0.01, offset_counts = 150}]')
    q = (LO + HI) / 2
    assert s.sample(79, 3, q, NO_FORCE) == 2048
    assert s.sample(80, 3, q, NO_FORCE) == 2048 + 150
    assert s.sample(5000, 3, q, NO_FORCE) == 2048 + 150
    assert s.sample(5000, 4, q, NO_FORCE) == 2048  # other channels untouched


def test_stuck_channel_holds_its_value() -> None:
    s = Sensors.from_config(CFG)
    s.add_fault(SensorFaultConfig(channel=5, kind="stuck", time_s=0.001))
    assert s.sample(0, 5, LO, NO_FORCE) == 0
    assert s.sample(8, 5, LO + 0.5 * (HI - LO), NO_FORCE) == 2048  # first sample at the fault
    assert s.sample(16, 5, HI, NO_FORCE) == 2048
    assert s.sample(900, 5, LO, NO_FORCE) == 2048


@pytest.mark.parametrize(("kind", "level"), [("saturate_high", FULL), ("saturate_low", 0)])
def test_saturated_channel(kind: str, level: int) -> None:
    s = sensors(f'sim.sensors.faults=[{{channel = 26, kind = "{kind}", time_s = 0.5}}]')
    q = (LO + HI) / 2
    assert s.sample(3999, 26, q, NO_FORCE) == 2048
    assert s.sample(4000, 26, q, NO_FORCE) == level
    assert s.sample(9000, 26, q, NO_FORCE) == level


def test_foot_force_from_strain_checks_the_leg() -> None:
    s = Sensors.from_config(CFG)
    with pytest.raises(ValueError):
        s.foot_force_from_strain(6, (2048, 2048, 2048))


@pytest.mark.parametrize(
    ("override", "reason"),
    [
        ('sim.sensors.faults=[{channel = 1, kind = "melted"}]', "is not one of"),
        ("sim.sensors.strain_matrix=[[1, 0, 0], [2, 0, 0], [0, 0, 1]]", "must be invertible"),
        ("sim.sensors.strain_matrix=[[1, 0, 0], [0, 1, 0]]", "3 rows"),
        ("sim.sensors.lpf_time_constant_s=-1", "lpf_time_constant_s must be"),
        ("sim.sensors.color=1", "unknown key"),
    ],
)
def test_config_validation(override: str, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        load_config(None, [override])


class ChainWrittenOut:
    """The ADC chain of the module docstring written out step by step on `Sensors.analog` (the
    code `Sensors.sample` had before its fast path): the reference it must equal to the bit."""

    def __init__(self, s: Sensors) -> None:
        self.s = s
        self.gauss = [random.Random(s.config.seed * 4096 + ch).gauss for ch in range(s.n_channels)]
        self.lpf = [math.nan] * s.n_channels
        self.lpf_tick = [0] * s.n_channels
        self.stuck: dict[int, int] = {}

    def quantise(self, value: float) -> int:
        return min(max(math.floor(value + 0.5), 0), self.s.max_count)

    def sample(self, tick: int, ch: int, q: np.ndarray, forces: np.ndarray) -> int:
        s = self.s
        value = s.analog(ch, q, forces)
        tau = s.config.lpf_time_constant_s * s.tick_hz
        if tau > 0.0:
            y = value if math.isnan(self.lpf[ch]) else (
                self.lpf[ch] + (1.0 - math.exp(-(tick - self.lpf_tick[ch]) / tau)) * (value - self.lpf[ch]))
            self.lpf[ch], self.lpf_tick[ch], value = y, tick, y
        if s.config.noise_counts:
            value += self.gauss[ch](0.0, s.config.noise_counts)
        for start, kind, offset, end in s._faults[ch] or []:
            if tick < start:
                break
            if kind == "slip" or (kind == "glitch" and tick < end):
                value += offset
            elif kind == "saturate_high":
                return s.max_count
            elif kind == "saturate_low":
                return 0
            elif kind == "stuck":
                return self.stuck.setdefault(ch, self.quantise(value))
        return self.quantise(value)


CHAIN_CONFIGS = [[], ["sim.sensors.noise_counts=2.5"], ["sim.sensors.lpf_time_constant_s=0.003"],
                 ["sim.sensors.noise_counts=40", "sim.sensors.lpf_time_constant_s=0.001",
                  "sim.sensors.pot_offset_counts=3.25", "sim.sensors.strain_offset_counts=-9",
                  "sim.sensors.seed=7"]]
CHAIN_CFGS = [load_config(None, [PLAIN_POTS, *ov]) for ov in CHAIN_CONFIGS]
FAULT_KINDS = ["slip", "stuck", "saturate_high", "saturate_low", "glitch"]


@settings(max_examples=80, deadline=None)
@given(st.integers(0, len(CHAIN_CONFIGS) - 1), st.integers(0, 2**32 - 1),
       st.lists(st.tuples(st.integers(0, 41), st.sampled_from(FAULT_KINDS), st.floats(0.0, 0.02),
                          st.floats(-300.0, 300.0), st.floats(0.0, 0.005)), max_size=4),
       st.booleans())
def test_sample_is_the_chain_written_out(case: int, seed: int,
                                         faults: list[tuple[int, str, float, float, float]],
                                         rows_as_lists: bool) -> None:
    """`Sensors.sample` (analog and rounding inline, per-channel constants) equals the chain
    step by step on `analog`, to the count, for random channels, ticks, angles (beyond the
    range too) and foot forces (an array, or its rows as lists as `SimHal` passes them), with
    noise, the filter, offsets and faults."""
    s = Sensors.from_config(CHAIN_CFGS[case])
    for ch, kind, time_s, offset, duration in faults:
        s.add_fault(SensorFaultConfig(channel=ch, kind=kind, time_s=time_s, offset_counts=offset,  # type: ignore[arg-type]
                                      duration_s=duration if kind == "glitch" else 0.0))
    ref = ChainWrittenOut(s)
    rng = np.random.default_rng(seed)
    tick = 0
    for i in range(300):
        tick += int(rng.integers(0, 12))
        q = LO + rng.uniform(-0.3, 1.3, LO.shape) * (HI - LO)
        forces = rng.normal(0.0, 150.0, (6, 3))
        for ch in rng.integers(0, s.n_channels, int(rng.integers(1, 4))).tolist():
            if i % 2:  # the input a few ulp from a rounding edge: an ulp off in the value shows
                near_rounding_edge(s, ch, q, forces, rng)
            feet = forces.tolist() if rows_as_lists else forces
            assert s.sample(tick, ch, q, feet) == ref.sample(tick, ch, q, forces), (tick, ch)


def near_rounding_edge(s: Sensors, ch: int, q: np.ndarray, forces: np.ndarray,
                       rng: np.random.Generator) -> None:
    """Set channel `ch`'s input (its joint's angle, or its leg's fz) so that its analog value
    lies a few ulp from a count's rounding edge k + 1/2 (unfiltered, noiseless)."""
    edge = float(rng.integers(0, FULL)) + 0.5
    if s.kind[ch] == _POT:
        j = s.index[ch]
        x = s.lo[ch] + (edge - s.offset[ch]) / s.gain[ch]
        q[j] = nudged(x, int(rng.integers(-4, 5)))
    elif s.kind[ch] == _STRAIN:
        leg = s.index[ch]
        c0, c1, c2 = s.row[ch]
        fx, fy = float(forces[leg, 0]), float(forces[leg, 1])
        forces[leg, 2] = nudged((edge - s.offset[ch] - c0 * fx - c1 * fy) / c2, int(rng.integers(-4, 5)))


def nudged(x: float, ulps: int) -> float:
    for _ in range(abs(ulps)):
        x = float(np.nextafter(x, math.copysign(math.inf, ulps)))
    return x


def test_fault_channel_outside_the_adc_is_refused() -> None:
    with pytest.raises(ValueError, match="outside"):
        sensors('sim.sensors.faults=[{channel = 50, kind = "stuck"}]')
