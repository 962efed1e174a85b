"""The robot's air system: 48 three-way valves, 48 cylinder chambers, 24 joint torques.

A deterministic step function with no I/O. Time is in scheduler ticks (8 kHz by default);
`set_valves` takes the commanded mask at tick times, `advance` is called at the mechanics
rate (every 8 ticks at 1 kHz) with the joint state and returns the joint torques.

Valves (seed section 6.2, Figure 36): each valve is a `valve.Valve`, analytic and
event-driven, with its own `ValveParams`. With `sim.valve_variability` v > 0 each valve k
draws two factors uniform in [1 - v, 1 + v] from `random.Random(sim.pneumatics.seed)`: a
delay factor d_k scaling both its open and close delays (so tau and 1/r scale by d_k; d_k is
floored at 0.05 so a delay never reaches 0), and a gain factor g_k scaling its orifice areas
(inlet and exhaust). v = 0 gives factors of exactly 1: identical valves. The APT is
tick-quantised exactly as in the bench (`valve.effective_tick`: the APT of tick m is the
model's at m + 1/2), and each `advance` integrates with the open time of every valve in the
step counted to the tick, so the 4 ms open / 1 ms close of the shared model hold here.

Chambers (three-way valving, seed chapter 1: "air is never trapped"): the chamber of an open
valve is connected to supply, of a shut one to atmosphere. A joint's `count` cylinders share
its two valves and are lumped into one extensor and one flexor chamber (areas and volumes
times count; the seed's 36 cylinders = 48 chambers of this model). State: the air mass m in
each chamber (kept as p and V), isothermal at `temperature_k` (lesson 7.3.1: the speed
depends on volume and pressure):

    volume      V_ext = A_ext x + n V_dead,   V_flex = A_flex (stroke - x) + n V_dead
    pressure    p = m R T / V                  (absolute; gauge = p - p_atm)
    flow        mdot(pu, pd) = CdA pu sqrt(2 k / ((k - 1) R T)) sqrt(pr^(2/k) - pr^((k+1)/k)),
                pr = pd / pu, and for pr below the critical ratio b = (2/(k+1))^(k/(k-1))
                = 0.528 the choked value mdot = CdA pu sqrt(k / (R T)) (2/(k+1))^((k+1)/(2(k-1)))
                (the standard compressible-orifice formula, e.g. ISO 6358's ideal nozzle;
                k = 1.4, R = 287.05 J/(kg K))
    mass        dm/dt = f mdot(p_s, p) - (1 - f) mdot(p, p_atm),  f = open fraction of the step

Moving the piston changes V at fixed m, so the pressure responds to motion (compression,
expansion) and the orifices restore it: this is the passive damping the seed sees from
coactivation (section 7.1.1). Filling is faster than venting because the filling flow is
driven by the full supply pressure (choked until the chamber passes 0.528 p_s) while the
venting flow falls with the chamber's own pressure (so even through equal orifices filling
is faster). The defaults `inlet_cda_m2` = 2.3e-6 m^2 and `exhaust_cda_m2` = 2.0e-6 m^2
(effective orifices of 1.71 and 1.60 mm; this project's fit, no valve data sheet) make the
extensor of a 1-1/16 in bore joint at mid-range (L1.bc_beta, 16.4 cm^3) reach 63 % of
supply 20 ms after its valve opens and fall to 37 % 33 ms after it closes: the seed's
Figure 38 time constants (inflate 50/(s+50) = 20 ms, exhaust 30/(s+30) = 33 ms) at that
volume. The dead volume (2 cm^3 per cylinder and chamber: ports, fittings and about 25 cm of
1/8 in bore tube from the manifold) is an estimate too. Smaller chambers
(a piston near its end, a 3/4 in bore) fill faster, bigger ones slower, and the rate
depends on pressure as well (`tests/test_pneumatics.py` checks these).

Integration: each `advance` (1 ms) first applies the volume change at fixed mass, then takes
`substeps` explicit steps on p at that volume (dp = R T / V dm), each with the step's open
fraction f of the valve and psi(pr) interpolated from a 20001-point table (`psi`, within
2e-6 of the formula, whose peak is 0.685; `orifice_flow` is the direct formula). The open
time inside the step is exact to the tick, its position within the step is not (at most 8
ticks of smear, well under the 20 ms fill time). Against 32 substeps, under 48 valves at
80 Hz PWM with the joints swinging, 2 substeps (default) stay within 0.7 % of supply (mean
0.08 %), 1 substep within 1.5 % (mean 0.17 %). After each substep the pressure is
clamped to [p_atm, p_atm + p_s]: the flow always points at the connected reservoir, so an
explicit step can only overshoot it, never cross the other bound; a piston rammed into a
chamber above supply is likewise clamped (the supply / relief absorbs it). So
0 <= gauge <= supply always.

Force and torque (per joint): F = p_ext A_ext - p_flex A_flex in gauge pressures (the
atmosphere on the rod's outer end, area A_ext - A_flex, makes gauge exact); through
`transmission.Transmissions`
torque = F r(q), minus the options: viscous damping c qdot and piston friction
n F_c r tanh(qdot / v_eps) (a smoothed Coulomb/stiction model; both 0 by default).

Cost (2 vCPU Firecracker VM, Python 3.11, best of 7 runs of 2 s simulated, all 48 valves
switching at 80 Hz PWM, 7.7 CPT edges per ms): `set_valves` every tick 12.7 us per ms (an
edge is one scalar `Valve.switch` and a few array writes, about 1.6 us; an unchanged mask
0.2 us); `advance` (vectorised numpy over the 48 chambers) about 53 us per call with 2
substeps, 37 us with 1; so 66 us (2 substeps) or 49 us (1) per 1 ms of simulated time,
and with the sensors sampled at 4 kHz 72 / 57 us: under the ~100 us budget.

Call order within the simulation: `set_valves(t, mask)` for every tick t at which the mask
may change, then `advance(to_tick, ...)` once all masks of ticks before to_tick are in (a
mask at to_tick itself may come before or after). `advance` uses the joint state it is
given for the whole step (the mechanics' state at the step's start: an explicit coupling at
the mechanics rate).
"""

from __future__ import annotations

import math
import random

import numpy as np
import numpy.typing as npt

from config.schema import PneumaticsConfig, Robot3Config, ValveModelConfig
from sim_backend.transmission import Transmissions
from sim_backend.valve import Valve, ValveParams

Array = npt.NDArray[np.float64]

GAMMA = 1.4  # air
R_AIR = 287.05  # J/(kg K)
CRITICAL_RATIO = (2.0 / (GAMMA + 1.0)) ** (GAMMA / (GAMMA - 1.0))  # 0.528
_CHOKED = math.sqrt(GAMMA) * (2.0 / (GAMMA + 1.0)) ** ((GAMMA + 1.0) / (2.0 * (GAMMA - 1.0)))
_SUBSONIC = math.sqrt(2.0 * GAMMA / (GAMMA - 1.0))
_INV_K = 1.0 / GAMMA


PSI_TABLE_POINTS = 20001  # psi(pr) on a uniform grid of pr in [0, 1] (interpolated linearly)


def psi(pr: Array) -> Array:
    """The dimensionless orifice flow function: mdot = CdA p_up psi(pr) / sqrt(R T)."""
    pr = np.minimum(pr, 1.0)
    r = pr**_INV_K
    sub = _SUBSONIC * np.sqrt(np.maximum(r * r - pr * r, 0.0))
    result: Array = np.where(pr <= CRITICAL_RATIO, _CHOKED, sub)
    return result


def orifice_flow(cda: Array | float, p_up: Array, p_down: Array | float, temperature_k: float) -> Array:
    """Mass flow (kg/s) from p_up to p_down (absolute, p_up >= p_down) through CdA (m^2)."""
    result: Array = cda * p_up * psi(np.asarray(p_down) / p_up) / math.sqrt(R_AIR * temperature_k)
    return result


def valve_factors(n: int, variability: float, seed: int) -> tuple[list[float], list[float]]:
    """Per valve (delay factor, gain factor), each uniform in [1 - v, 1 + v], seeded."""
    rng = random.Random(seed)
    delay, gain = [], []
    for _ in range(n):
        delay.append(max(0.05, rng.uniform(1.0 - variability, 1.0 + variability)))
        gain.append(max(0.0, rng.uniform(1.0 - variability, 1.0 + variability)))
    return delay, gain


class Pneumatics:
    """Valves, chambers and transmissions of every joint. Chamber j is joint j's extensor,
    chamber J + j its flexor (J joints); `chamber_valve[c]` is the valve number feeding c."""

    def __init__(self, cfg: Robot3Config) -> None:
        pc: PneumaticsConfig = cfg.sim.pneumatics
        joints = cfg.robot.joints
        self.config = pc
        self.tick_hz = cfg.llc.tick_hz
        self.tick_s = 1.0 / self.tick_hz
        self.n_joints = len(joints)
        self.n_valves = cfg.robot.valves
        n = 2 * self.n_joints
        self.p_atm = pc.atmosphere_pa
        self.p_supply = pc.atmosphere_pa + pc.supply_pa  # absolute
        self.rt = R_AIR * pc.temperature_k

        chamber_valve = [j.extensor_valve for j in joints] + [j.flexor_valve for j in joints]
        self.chamber_valve = tuple(chamber_valve)
        self._chamber_of_valve = [-1] * self.n_valves
        for c, v in enumerate(chamber_valve):
            self._chamber_of_valve[v] = c

        self.delay_factor, self.gain_factor = valve_factors(
            self.n_valves, cfg.sim.valve_variability, pc.seed
        )
        vm = cfg.valve_model
        self.valve_params: list[ValveParams] = []
        for k in range(self.n_valves):
            d = self.delay_factor[k]
            scaled = ValveModelConfig(vm.open_delay_cold_s * d, vm.close_delay_full_s * d, vm.threshold)
            self.valve_params.append(ValveParams.from_config(scaled).in_ticks(self.tick_hz))
        self.valves = [Valve(p) for p in self.valve_params]

        gain = np.array([self.gain_factor[v] for v in chamber_valve])
        self.inlet_cda: Array = pc.inlet_cda_m2 * gain
        self.exhaust_cda: Array = pc.exhaust_cda_m2 * gain

        self.transmissions = Transmissions(joints, pc.stroke_margin)
        count = np.array([float(j.cylinder.count) for j in joints])
        self.a_ext: Array = np.array([j.cylinder.extensor_area_m2 for j in joints])
        self.a_flex: Array = np.array([j.cylinder.flexor_area_m2 for j in joints])
        self.dead: Array = pc.dead_volume_m3 * count
        self.count = count
        stroke = self.transmissions.stroke_m
        # V = vol_x x + vol_0 on the (2, J) chamber layout; F = sum(P area_signed) - force_atm
        self._vol_x: Array = np.stack([self.a_ext, -self.a_flex])
        self._vol_0: Array = np.stack([self.dead, self.a_flex * stroke + self.dead])
        self._force_atm: Array = self.p_atm * (self.a_ext - self.a_flex)
        self.damping = pc.damping_n_m_s
        self.friction_n: Array = pc.friction_n * count
        self.friction_v = pc.friction_velocity_rad_s
        self.substeps = pc.substeps

        # flow coefficients: mdot = c psi(pr) p_up (see `orifice_flow`); psi tabulated
        inv = 1.0 / math.sqrt(self.rt)
        self._c_in: Array = self.inlet_cda * inv * self.p_supply
        self._c_out: Array = self.exhaust_cda * inv
        self._psi_x: Array = np.linspace(0.0, 1.0, PSI_TABLE_POINTS)
        self._psi_y: Array = psi(self._psi_x)
        self._pr: Array = np.empty(2 * n)
        self._n = n
        self.volume: Array = np.zeros(n)
        self.p: Array = np.zeros(n)  # absolute
        self.open_at_edge: Array = np.zeros(n)  # 1.0 / 0.0 per chamber's valve
        self.change_tick: Array = np.full(n, math.inf)  # effective tick of the pending APT change
        self.acc_open: Array = np.zeros(n)  # open ticks since the last advance
        self.acc_from: Array = np.zeros(n)  # the tick acc_open is counted up to
        self.open_fraction: Array = np.zeros(n)  # of the last advance
        self.force: Array = np.zeros(self.n_joints)
        self.torque: Array = np.zeros(self.n_joints)
        self.reset()

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Pneumatics:
        return cls(cfg)

    def reset(self, joint_angles: Array | None = None) -> None:
        """Tick 0: valves cold and shut, chambers vented, pistons at `joint_angles` (mid-range
        if not given)."""
        self.tick = 0
        self.mask = 0
        for v in self.valves:
            v.reset()
        q = self.transmissions.mid_rad if joint_angles is None else np.asarray(joint_angles, float)
        self.volume = self._volumes(self.transmissions.piston_position(q))
        self.p = np.full(2 * self.n_joints, self.p_atm)
        self.open_at_edge[:] = 0.0
        self.change_tick[:] = math.inf
        self.acc_open[:] = 0.0
        self.acc_from[:] = 0.0
        self.open_fraction[:] = 0.0
        self.force[:] = 0.0
        self.torque[:] = 0.0

    def _volumes(self, x: Array) -> Array:
        n = self.n_joints
        v: Array = np.empty(2 * n)
        ve, vf = v[:n], v[n:]
        np.multiply(self.a_ext, x, out=ve)
        ve += self._vol_0[0]
        np.multiply(self._vol_x[1], x, out=vf)
        vf += self._vol_0[1]
        return v

    # ---- the tick path ----------------------------------------------------------------------
    def set_valves(self, tick: int, mask: int) -> None:
        """The commanded mask (bit k = valve k energized) from the start of `tick` on."""
        changed = (mask ^ self.mask) & ((1 << self.n_valves) - 1)
        if not changed:
            return
        if tick < self.tick:
            raise ValueError(f"valve mask at tick {tick} is before tick {self.tick}")
        self.mask = mask
        chamber_of = self._chamber_of_valve
        oa, ct, acc, frm = self.open_at_edge, self.change_tick, self.acc_open, self.acc_from
        while changed:
            low = changed & -changed
            changed ^= low
            k = low.bit_length() - 1
            valve = self.valves[k]
            c = chamber_of[k]
            if c < 0:  # a valve no chamber uses: keep its model for the truth accessors
                valve.switch(tick, mask & low != 0)
                continue
            a, t = frm[c], float(tick)
            change = ct[c]
            if oa[c]:  # open time in [a, tick) of the phase that ends now
                acc[c] += max(0.0, min(change, t) - a)
            else:
                acc[c] += max(0.0, t - max(change, a))
            frm[c] = t
            valve.switch(tick, mask & low != 0)
            # the APT over [tick, ...): flips at the effective tick of the model's change
            change = valve.change_time
            eff = math.ceil(change - 0.5) if change != math.inf else math.inf
            if eff <= tick:  # the new phase flips within this tick's first half
                oa[c] = 0.0 if valve.open_at_edge else 1.0
                ct[c] = math.inf
            else:
                oa[c] = 1.0 if valve.open_at_edge else 0.0
                ct[c] = eff

    def advance(self, to_tick: int, joint_angles: Array, joint_velocities: Array) -> Array:
        """Advance the air from the last call to `to_tick` with the joints at `joint_angles`
        (rad) moving at `joint_velocities` (rad/s); returns the joint torques (N m, 24) at
        `to_tick`, to be applied over the next mechanics step."""
        t0 = self.tick
        span = to_tick - t0
        if span < 0:
            raise ValueError(f"advance to tick {to_tick} is before tick {t0}")
        qd = joint_velocities
        x, arm = self.transmissions.geometry(np.asarray(joint_angles, dtype=float))
        volume = self._volumes(x)
        rt = self.rt
        p_lo, p_hi = self.p_atm, self.p_supply
        if span > 0:
            # open ticks of each valve in [acc_from, to_tick) of its current phase (APT
            # `open_at_edge`, flipping at `change_tick`; a change already behind acc_from
            # clips to it, so flipped phases need no bookkeeping), plus those before
            a = self.acc_from
            d1 = np.minimum(np.maximum(self.change_tick, a), float(to_tick)) - a
            tail = np.where(self.open_at_edge > 0.0, d1, (to_tick - a) - d1)
            f = (self.acc_open + tail) * (1.0 / span)
            self.open_fraction = f
            self.acc_open.fill(0.0)
            a.fill(float(to_tick))
            # the volume change at fixed mass, then explicit steps on p at fixed volume
            # (dp = R T / V dm), psi from its table: one interp over both orifices of all chambers
            p = self.p * (self.volume / volume)  # isothermal, at fixed mass
            np.minimum(np.maximum(p, p_lo, out=p), p_hi, out=p)
            g = (span * self.tick_s / self.substeps * rt) / volume
            a_in = f * g * self._c_in  # dp per unit psi, filling (p_up = supply)
            a_out = (1.0 - f) * g * self._c_out  # dp per unit psi and Pa of p_up, venting
            pr, inv_ps, n = self._pr, 1.0 / p_hi, self._n
            table_x, table_y = self._psi_x, self._psi_y
            for _ in range(self.substeps):
                np.multiply(p, inv_ps, out=pr[:n])
                np.divide(p_lo, p, out=pr[n:])
                psi_ = np.interp(pr, table_x, table_y)
                p += a_in * psi_[:n] - a_out * psi_[n:] * p
                np.minimum(np.maximum(p, p_lo, out=p), p_hi, out=p)
        else:
            p = np.minimum(np.maximum(self.p * (self.volume / volume), p_lo), p_hi)
        self.p = p
        self.volume = volume
        self.tick = to_tick
        n = self.n_joints
        force = p[:n] * self.a_ext - p[n:] * self.a_flex - self._force_atm
        torque = force * arm
        if self.damping:
            torque = torque - self.damping * np.asarray(qd, dtype=float)
        if self.config.friction_n:
            torque = torque - self.friction_n * arm * np.tanh(np.asarray(qd, dtype=float) / self.friction_v)
        self.force = force
        self.torque = torque
        return torque

    # ---- truth (not the tick path) ------------------------------------------------------------
    def chamber_pressures_pa(self) -> Array:
        """Gauge pressure (Pa) per chamber at the last `advance`: [j] joint j's extensor,
        [J + j] its flexor."""
        result: Array = self.p - self.p_atm
        return result

    def air_mass_kg(self) -> Array:
        """Air mass per chamber (kg), chamber order as `chamber_pressures_pa`."""
        result: Array = self.p * self.volume / self.rt
        return result

    def joint_pressures_pa(self) -> Array:
        """(24, 2) gauge pressures, columns extensor and flexor."""
        return self.chamber_pressures_pa().reshape(2, -1).T.copy()

    def forces_n(self) -> Array:
        """Net cylinder force per joint (N, positive extends) at the last `advance`."""
        return self.force.copy()

    def torques_nm(self) -> Array:
        return self.torque.copy()

    def valve_energized(self) -> list[bool]:
        """The CPT per valve number."""
        return [v.energized for v in self.valves]

    def valve_open(self, tick: int) -> list[bool]:
        """The (tick-quantised) APT over `tick` per valve number (tick >= the last edge)."""
        out = []
        for k, v in enumerate(self.valves):
            c = self._chamber_of_valve[k]
            if c < 0:
                out.append(v.is_open(tick + 0.5))
            else:
                out.append(bool(self.open_at_edge[c]) != (tick >= self.change_tick[c]))
        return out

    def valve_currents(self, tick: int) -> list[float]:
        """The valve model's 'current' (0..1) per valve number at `tick`."""
        return [v.current(float(tick)) for v in self.valves]
