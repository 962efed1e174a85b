"""The robot's analog sensors through the 12-bit ADC: 24 joint pots and 18 strain channels.

A deterministic step function with no I/O: `Sensors.sample` reads one channel per call, a
handful of float operations on Python scalars. When every channel is plain (no filter, no
noise, no fault: the defaults) a reading depends on the mechanics state alone, and `SimHal`
takes every channel at once per mechanics step instead (`sensor_kernels.plain_counts`, compiled,
the same arithmetic from `channel_table`: the same counts).

Pots (one per joint, channel `JointConfig.pot_channel`): the joint's range maps linearly
onto the full scale, min_rad -> 0 and max_rad -> 2^bits - 1 (lesson 7.3.2: sensor travel
matched to the joint range), clipped outside the range.

Strain gages (three per leg, `LegConfig.strain_channels` = IPF, IPT, OPT; seed Figure 2).
Each gage pair reads a bending moment that is, for a fixed leg posture, linear in the foot
force f = (fx, fy, fz) (N, in the leg frame: fx along the leg plane's horizontal, fy out of
the leg plane, fz up; `Mechanics.leg_frame_forces` gives it, fixed to the coxa so it turns
with the body-coxa joints and the body). The model is one constant calibration matrix per leg,

    counts = mid + C f,   C = (half_scale / strain_full_scale_n) M     (counts per N)

with mid = half_scale = (2^bits - 1) / 2 and M, rows IPF, IPT, OPT, and the full-scale force
from the robot's calibration `robot.strain` (`matrix`, `full_scale_n`), which the LLC converts
counts back to force with (`llc.control.strain`), so gages and controller agree by
construction. `sim.sensors.strain_matrix` / `strain_full_scale_n`, when set, replace them for
the simulated gages only: a robot whose gages differ from its calibration. (`Robot3Config`
fills the unset sim keys in from `robot.strain`; this module reads `sim.sensors`.) The default M
is this project's choice, shaped after Figure 2: the in-plane gages (IPF,
IPT) see only in-plane forces, IPF mostly the vertical load (long femur lever) and IPT mostly
the in-plane horizontal one; the out-of-plane gage (OPT) mostly the out-of-plane force:

    M = [[0.30, 0.00, 1.00],     IPF
         [0.80, 0.00, 0.45],     IPT
         [0.10, 1.00, 0.15]]     OPT     (det = 0.665, condition number 2.6)

so a foot force of `strain_full_scale_n` (200 N, 1.5 robot weights) along a unit row reads
half scale. The foot force is recovered by the inverse: f = C^-1 (counts - mid)
(`foot_force_from_strain`, numpy, for tests and tools; the LLC's real-time version is
`llc.control.strain.StrainCalibration`), the inverse of the seed's calibration; a reading error
of half a count becomes at most ||C^-1||_inf / 2 newtons (0.11 N by default).

The ADC chain per sample, in this order: analog value (counts, float) + offset
(`pot_offset_counts` / `strain_offset_counts`) -> first-order low-pass (`lpf_time_constant_s`;
state advanced exactly over the ticks since the channel's last sample with its input held,
y += (1 - e^(-dt/tau)) (x - y); the first sample starts the filter at its input) -> seeded
Gaussian noise (`noise_counts`, one `random.Random` per channel, so a channel's noise does
not depend on which other channels are read) -> faults -> round -> clip to 0..2^bits - 1.

Faults (`sim.sensors.faults`, or `add_fault`), each from its time on (tick = round(time_s
tick_hz)): slip adds `offset_counts` (a pot slipping on its shaft); stuck holds the reading
of the first sample at or after its time; saturate_high / saturate_low read full scale / 0;
glitch adds `offset_counts` for `duration_s` (at least one tick), then passes.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from config.schema import Robot3Config, SensorFaultConfig
from sim_backend import sensor_kernels as kernels

Array = npt.NDArray[np.float64]
Forces = Array | Sequence[Sequence[float]]  # (6, 3): an array, or its rows as lists (`SimHal`)

_UNWIRED, _POT, _STRAIN = kernels.UNWIRED, kernels.POT, kernels.STRAIN  # the channel kinds
_ATTACHED = 3  # wired to another sensor's output (`attach`): not a kind the kernel knows


class Sensors:
    """Every ADC channel: a pot, a strain gage or unwired (reads mid-scale plus noise)."""

    def __init__(self, cfg: Robot3Config) -> None:
        sc = cfg.sim.sensors
        self.config = sc
        self.tick_hz = cfg.llc.tick_hz
        self.n_channels = cfg.robot.adc.channels
        self.max_count = cfg.robot.adc.max_count
        self.mid = self.max_count / 2.0
        n = self.n_channels
        self.kind = [_UNWIRED] * n
        self.index = [0] * n  # joint index (pot) or leg index (strain)
        self.offset = [self.mid] * n  # counts at zero input (pot: at min_rad), plus the offset
        self.gain = [0.0] * n  # pot: counts per rad
        self.lo = [0.0] * n  # pot: min_rad
        self.row: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * n  # strain: counts per N

        for j, joint in enumerate(cfg.robot.joints):
            ch = joint.pot_channel
            self.kind[ch], self.index[ch] = _POT, j
            lo, hi = joint.pot_span(cfg.robot.adc.pot_margin_rad)
            self.lo[ch] = lo
            self.gain[ch] = self.max_count / (hi - lo)
            self.offset[ch] = sc.pot_offset_counts
        per_newton = self.mid / sc.strain_full_scale_n
        self.matrix: Array = per_newton * np.array(sc.strain_matrix, dtype=float)  # C, counts per N
        self.inverse: Array = np.asarray(np.linalg.inv(self.matrix), dtype=np.float64)
        self.leg_names = tuple(leg.name for leg in cfg.robot.legs)
        for leg_index, leg in enumerate(cfg.robot.legs):
            for r, ch in enumerate(leg.strain_channels):
                self.kind[ch], self.index[ch] = _STRAIN, leg_index
                row = self.matrix[r]
                self.row[ch] = (float(row[0]), float(row[1]), float(row[2]))
                self.offset[ch] = self.mid + sc.strain_offset_counts

        tau = sc.lpf_time_constant_s * self.tick_hz  # in ticks
        self._lpf_tau = tau
        # `sample`'s fast path (the HAL samples a channel every tick): each channel's constants
        # of `analog` in one tuple, and whether the chain after it is only the rounding (no
        # filter, no noise, no fault; the defaults)
        self._pot_consts: list[tuple[int, float, float, float]] = [
            (self.index[ch], self.offset[ch], self.gain[ch], self.lo[ch]) for ch in range(n)]
        self._strain_consts: list[tuple[int, float, float, float, float]] = [
            (self.index[ch], self.offset[ch], *self.row[ch]) for ch in range(n)]
        self._plain = [tau <= 0.0 and not sc.noise_counts] * n
        self.all_plain = all(self._plain)  # every channel a function of the state alone
        self._faults: list[list[tuple[int, str, float, int]] | None] = [None] * n
        self._attached: list[Callable[[int], float] | None] = [None] * n  # `attach`
        for fault in sc.faults:
            self.add_fault(fault)
        self.reset()
        # compile (or load numba's cache) here, not in a tick: the types `SimHal` passes
        kernels.plain_counts(np.zeros(1), np.zeros((1, 6)), np.zeros((1, 9)),
                             np.zeros((kernels.LEG_ROWS, 0)), np.zeros((kernels.CHANNEL_ROWS, 0)),
                             self.max_count, np.zeros(0, dtype=np.int64))

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Sensors:
        return cls(cfg)

    def reset(self) -> None:
        n = self.n_channels
        seed = self.config.seed
        self._gauss = [random.Random(seed * 4096 + ch).gauss for ch in range(n)]
        self._lpf_state = [math.nan] * n
        self._lpf_tick = [0] * n
        self._stuck: list[int | None] = [None] * n

    def add_fault(self, fault: SensorFaultConfig) -> None:
        """Inject a fault (see the module docstring); takes effect at its time."""
        if not 0 <= fault.channel < self.n_channels:
            raise ValueError(f"fault channel {fault.channel} is outside 0..{self.n_channels - 1}")
        start = round(fault.time_s * self.tick_hz)
        end = start + max(1, round(fault.duration_s * self.tick_hz)) if fault.kind == "glitch" else -1
        entry = (start, fault.kind, fault.offset_counts, end)
        faults = self._faults[fault.channel]
        if faults is None:
            faults = self._faults[fault.channel] = []
        faults.append(entry)
        faults.sort(key=lambda e: e[0])
        self._plain[fault.channel] = False
        self.all_plain = False

    def channel_table(self) -> Array:
        """Every channel's constants as `sensor_kernels.plain_counts` takes them (CH_* rows, a
        column per channel): kind, joint or leg index, offset, pot gain and min_rad, strain row;
        an unwired channel's offset is mid-scale (what `sample` reads for it)."""
        k = kernels
        table: Array = np.zeros((k.CHANNEL_ROWS, self.n_channels))
        for ch in range(self.n_channels):
            kind = self.kind[ch]
            table[k.CH_KIND, ch] = kind
            table[k.CH_INDEX, ch] = self.index[ch]
            table[k.CH_OFFSET, ch] = self.offset[ch] if kind in (_POT, _STRAIN) else self.mid
            table[k.CH_GAIN, ch] = self.gain[ch]
            table[k.CH_LO, ch] = self.lo[ch]
            table[k.CH_C0:k.CH_C2 + 1, ch] = self.row[ch]
        return table

    def attach(self, channel: int, analog: Callable[[int], float]) -> None:
        """Wire an unwired channel to another sensor's analog output, counts (float) at a tick
        (the rate gyro, `sim_backend.gyro`); the ADC chain after it is every channel's."""
        if not 0 <= channel < self.n_channels or self.kind[channel] != _UNWIRED:
            raise ValueError(f"channel {channel} is not an unwired channel of 0..{self.n_channels - 1}")
        self.kind[channel], self._attached[channel] = _ATTACHED, analog
        # its value is the other sensor's at the tick read, not the plant state's: every read
        # goes channel by channel (`SimHal._sample_each`), never the compiled table
        self.all_plain = False

    # ---- the tick path ------------------------------------------------------------------------
    def analog(self, channel: int, joint_angles: Array, foot_forces: Forces) -> float:
        """The noiseless, unfiltered, unclipped reading of `channel` in counts (`sample` has
        it inline: the same expressions); an attached channel's is its sensor's output at tick
        0, which is that sensor's own noise and all (`attach`)."""
        kind = self.kind[channel]
        if kind == _POT:
            q = float(joint_angles[self.index[channel]])
            return self.offset[channel] + self.gain[channel] * (q - self.lo[channel])
        if kind == _STRAIN:
            fx, fy, fz = foot_forces[self.index[channel]]
            c0, c1, c2 = self.row[channel]
            return self.offset[channel] + c0 * float(fx) + c1 * float(fy) + c2 * float(fz)
        attached = self._attached[channel]
        return self.mid if attached is None else attached(0)

    def sample(self, tick: int, channel: int, joint_angles: Array, foot_forces: Forces) -> int:
        """The ADC counts of `channel` sampled at `tick`. joint_angles: (24,) rad;
        foot_forces: (6, 3) N, one row per leg in config order, leg frame (an array, or its
        rows as lists)."""
        # `analog` inline, then for a plain channel `_quantise` inline: one call a sample,
        # not three (tests/test_sensors.py checks it against the chain written out)
        kind = self.kind[channel]
        if kind == _POT:
            j, offset, gain, lo = self._pot_consts[channel]
            value = offset + gain * (float(joint_angles[j]) - lo)
        elif kind == _STRAIN:
            leg, offset, c0, c1, c2 = self._strain_consts[channel]
            fx, fy, fz = foot_forces[leg]
            value = offset + c0 * float(fx) + c1 * float(fy) + c2 * float(fz)
        else:
            attached = self._attached[channel]
            value = self.mid if attached is None else attached(tick)
        if self._plain[channel]:
            c = math.floor(value + 0.5)
            if c > self.max_count:
                return self.max_count
            return c if c > 0 else 0
        return self._filtered(tick, channel, value)

    def _filtered(self, tick: int, channel: int, value: float) -> int:
        """The chain after the analog value (filter, noise, faults, rounding) for `sample`."""
        tau = self._lpf_tau
        if tau > 0.0:
            y = self._lpf_state[channel]
            if y != y:  # first sample: the filter starts settled at its input
                y = value
            else:
                dt = tick - self._lpf_tick[channel]
                if dt < 0:
                    raise ValueError(f"channel {channel}: sample at tick {tick} is before tick "
                                     f"{self._lpf_tick[channel]}")
                y += (1.0 - math.exp(-dt / tau)) * (value - y)
            self._lpf_state[channel] = y
            self._lpf_tick[channel] = tick
            value = y
        noise = self.config.noise_counts
        if noise:
            value += self._gauss[channel](0.0, noise)
        faults = self._faults[channel]
        if faults is not None:
            for start, kind, offset, end in faults:
                if tick < start:
                    break
                if kind == "slip":
                    value += offset
                elif kind == "glitch":
                    if tick < end:
                        value += offset
                elif kind == "saturate_high":
                    return self.max_count
                elif kind == "saturate_low":
                    return 0
                else:  # stuck
                    held = self._stuck[channel]
                    if held is None:
                        held = self._stuck[channel] = self._quantise(value)
                    return held
        return self._quantise(value)

    def _quantise(self, value: float) -> int:
        c = math.floor(value + 0.5)
        if c > self.max_count:
            return self.max_count
        return c if c > 0 else 0

    # ---- the inverse (what the controller does with the counts) ---------------------------------
    def foot_force_from_strain(self, leg: int, counts: Array | tuple[int, int, int]) -> Array:
        """The foot force (N, leg frame) of leg `leg` (index in config order) from its three
        strain readings (IPF, IPT, OPT counts): f = C^-1 (counts - mid). The same matrix for
        every leg; `leg` is checked and kept for per-leg calibrations."""
        if not 0 <= leg < len(self.leg_names):
            raise ValueError(f"leg {leg} is outside 0..{len(self.leg_names) - 1}")
        c = np.asarray(counts, dtype=float) - self.mid
        result: Array = self.inverse @ c
        return result

    def strain_counts_exact(self, foot_force: Array) -> Array:
        """C f + mid, unrounded (for tests and calibration tools)."""
        result: Array = self.matrix @ np.asarray(foot_force, dtype=float) + self.mid
        return result
