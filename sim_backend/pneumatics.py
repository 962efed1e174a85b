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
tick-quantised exactly as in the rig (`valve.effective_tick`: the APT of tick m is the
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
                (p_s: the leg manifold's pressure when the supply network is on, below)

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

Supply network (seed 7.1.1, off by default): "the hoses and manifolds that bring high-pressure
air to the solenoids represent a tree-like pipe network of decreasing cross-section", so a
valve that calls for air leaves less for its neighbours; the seed writes the result as
G F_D = F_A (48 x 48) and notes that the controller assumes G = identity. Rather than
prescribe G, the model builds the pipe tree and G follows from it:

    regulator (p_s) --supply line--> main manifold --branch line, one per leg--> leg manifold
    --> the inlets of that leg's valves (joint j's two valves belong to its `leg`)

Each line is an orifice of effective area `supply_line_cda_m2` / `manifold_line_cda_m2`
(times a per-branch factor uniform in [1 - s, 1 + s], s = `manifold_spread`, from its own
`random.Random` stream of `sim.pneumatics.seed`, floored at 0.05 so no leg is cut off), with
the same mdot as the valves; each manifold is an isothermal air mass in a fixed volume
(`main_manifold_volume_m3`, `manifold_volume_m3`), and a valve's inlet flow comes out of its
leg manifold's mass and is driven by that manifold's pressure instead of p_s:

    dm_leg/dt  = mdot_branch(p_main, p_leg) - sum over the leg's chambers of f mdot(p_leg, p)
    dm_main/dt = mdot_supply(p_s, p_main) - sum of the branch flows

(flows run one way, downstream; a chamber above its manifold takes nothing). A CdA of 0 makes
a line ideal: its node sits at the upstream pressure (main: p_s; legs: p_main), and with
both 0 the code path is the model without the network, to the bit (`tests/test_pneumatics.py`
holds hashes recorded before the network existed). What it gives: with the supply line on,
48 valves opening together fill slowly and a PWM valve's mean pressure falls when all the
others run (droop, a G near a scaled identity plus a uniform coupling); with the branch lines
on, a valve loses pressure to the other valves of its own leg but not to other legs' (G block
diagonal by leg). The volumes are estimates, used only when a line is on: a leg manifold block
of 10 to 15 cm^3 and about 1 m of 1/4 in bore hose up the leg, 40 cm^3; the regulator, main
manifold and a few metres of 3/8 in hose, 300 cm^3. Suggested lines: 2e-5 m^2 for the supply
(a regulator of Cv about 1) and 1e-5 m^2 per branch; at those the leg manifolds swing by up
to 25 % of supply under 48 valves at 50 % PWM in phase. The network starts charged to supply;
`manifold_pressures_pa` reads it.

Integration: each `advance` (1 ms) first applies the volume change at fixed mass, then takes
`substeps` explicit steps on p at that volume (dp = R T / V dm), each with the step's open
fraction f of the valve and psi(pr) interpolated from a 20001-point table (`psi`, within
2e-6 of the formula, whose peak is 0.685; `orifice_flow` is the direct formula). The
table is read by direct index on its uniform grid (`_psi_lookup`: the same segment and the
same arithmetic as np.interp, so the same bits, without np.interp's bisection through 320 kB
of table, which missed the cache and was the largest single cost). The open
time inside the step is exact to the tick, its position within the step is not (at most 8
ticks of smear, well under the 20 ms fill time). Against 32 substeps, under 48 valves at
80 Hz PWM with the joints swinging, 2 substeps (default) stay within 0.7 % of supply (mean
0.08 %), 1 substep within 1.5 % (mean 0.17 %). After each substep the pressure is
clamped to [p_atm, p_atm + p_s]: the flow always points at the connected reservoir, so an
explicit step can only overshoot it, never cross the other bound; a piston rammed into a
chamber above supply is likewise clamped (the supply / relief absorbs it). So
0 <= gauge <= supply always, for the chambers and the network's nodes alike.

The network's nodes take the same substeps, more if a node is stiff: an explicit step on a
node whose lines can move it by a fraction k of its pressure per step chatters once k nears
1 (orifice flow has an infinite slope at pr = 1), so each `advance` takes
max(substeps, ceil(dt r / 0.1)) steps, r = sqrt(R T) psi_max (sum of the node's line and
inlet CdAs) / V, the largest over the nodes (`NODE_STEP_MAX`). The suggested lines and
volumes need 2 steps per 1 ms and stay within 1.1 % of supply of 64 substeps; 5 cm^3 leg
manifolds on 5e-5 m^2 branches behind a 50 cm^3 main manifold on 5e-4 m^2 need 32 (at 2 they
would chatter by 40 % of supply; at 32, within 1 % of 64 substeps), and the config refuses a
line CdA above 10 m^-1 times its node's volume (about 20 steps for that line alone).

Force and torque (per joint): F = p_ext A_ext - p_flex A_flex in gauge pressures (the
atmosphere on the rod's outer end, area A_ext - A_flex, makes gauge exact); through
`transmission.Transmissions`
torque = F r(q), minus the options: viscous damping c qdot and piston friction
n F_c r tanh(qdot / v_eps) (a smoothed Coulomb/stiction model; both 0 by default).

Cost (2 vCPU Firecracker VM, Python 3.11, numpy 2.4; `advance` + `set_valves` per 1 ms of
simulated time with all 48 valves switching at 80 Hz PWM, 7.7 CPT edges per ms, the joints
swinging; medians of 7 runs of 2 s simulated, interleaved with the previous code on a shared,
noisy machine, best runs in brackets): `set_valves` every tick 17 us per ms (an edge is one
scalar `Valve.switch` and a few array writes, about 1.6 us; an unchanged mask 0.2 us);
`advance` (vectorised numpy over the 48 chambers into preallocated buffers) 40 us (36) per
call with 2 substeps, 33 us (31) with 1, where the code before the table lookup and buffer
rewrite took 55 (50) and 40 (38); so about 57 us (2 substeps) or 50 us (1) per 1 ms of
simulated time, plus about 6 us for the sensors sampled at 4 kHz: under the ~100 us budget.
The supply network costs more: 71 us (60) per `advance` with both lines on, 60 (51) with the
supply line only, 63 (58) with the branch lines only (2 steps each at the suggested values).
Since then the tick path is compiled (`air_kernels`): `set_valves` only checks and queues an
edge, and each `advance` is one compiled call (`air_kernels.advance_air`: the queued edges,
the linkage, the pistons, the open fractions, the integration, the torques) on tables of
rows, since in the walk, among the rest of the run, a call's dispatch (~0.18 us an array
argument) cost more than most of its arithmetic: `advance` ~3.5 us warm, ~12 us in the walk
(`bench sim`'s plant.air), `set_valves` ~0.4 us warm, ~1.2 us in the walk.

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
from kinematics.linkage import Transmissions
from sim_backend import air_kernels as kernels
from sim_backend.valve import ValveParams, phase_current

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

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


def branch_factors(n: int, spread: float, seed: int) -> list[float]:
    """Per branch line of the supply network a CdA factor uniform in [1 - s, 1 + s], seeded
    (its own stream, so it does not repeat the valve factors of the same seed), floored at
    0.05 so no leg is ever cut off. s = 0 gives factors of exactly 1."""
    rng = random.Random(f"manifold-branches-{seed}")
    return [max(0.05, rng.uniform(1.0 - spread, 1.0 + spread)) for _ in range(n)]


NODE_STEP_MAX = 0.1  # largest choked-flow pressure change per substep of a network node, / p
EDGE_QUEUE = 64  # valve edges `set_valves` queues for `advance` at most (then applies them)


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
        self._chamber_of: IntArray = np.full(self.n_valves, -1, dtype=np.intp)  # valve -> chamber, -1: none
        for c, v in enumerate(chamber_valve):
            self._chamber_of[v] = c

        self.delay_factor, self.gain_factor = valve_factors(
            self.n_valves, cfg.sim.valve_variability, pc.seed
        )
        vm = cfg.valve_model
        self.valve_params: list[ValveParams] = []
        for k in range(self.n_valves):
            d = self.delay_factor[k]
            scaled = ValveModelConfig(vm.open_delay_cold_s * d, vm.close_delay_full_s * d, vm.threshold)
            self.valve_params.append(ValveParams.from_config(scaled).in_ticks(self.tick_hz))
        # each valve's model at its last edge (`air_kernels` rows), and its constants: views of
        # one table, what the compiled calls take
        constants = np.array([p.switch_constants() for p in self.valve_params]).T
        self._valves: Array = np.zeros((kernels.VALVE_STATE_ROWS + len(constants), self.n_valves))
        self._valve_state: Array = self._valves[:kernels.VALVE_STATE_ROWS]
        self._valve_constants: Array = self._valves[kernels.VALVE_STATE_ROWS:]
        self._valve_constants[:] = constants
        self._edge_floor = 0  # no edge before this tick: the latest edge's, or the air's if later
        self._valve_bits = (1 << self.n_valves) - 1
        # valve edges (tick, mask, changed) not yet applied to the valve and chamber state:
        # `set_valves` queues them, `advance` applies them in its one compiled call (a call of
        # their own cost more than the edges' arithmetic), `_apply_edges` before a read
        self._edges: IntArray = np.zeros((EDGE_QUEUE, 3), dtype=np.int64)
        # a flat view of it for `set_valves`: three scalar stores cost half of a row's from a
        # tuple, and a memoryview's two thirds of a numpy view's (no numpy scalar machinery)
        self._edge_words = self._edges.data.cast("B").cast("q")
        self._n_edges = 0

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
        self.damping = float(pc.damping_n_m_s)  # a float always: the kernels compile for one type
        self.friction_n: Array = pc.friction_n * count
        self._friction = bool(pc.friction_n)
        self.friction_v = pc.friction_velocity_rad_s
        self.substeps = pc.substeps

        # flow coefficients: mdot = c psi(pr) p_up (see `orifice_flow`); psi tabulated
        inv = 1.0 / math.sqrt(self.rt)
        self._c_in: Array = self.inlet_cda * inv * self.p_supply
        self._c_out: Array = self.exhaust_cda * inv
        self._psi_x: Array = np.linspace(0.0, 1.0, PSI_TABLE_POINTS)
        self._psi_y: Array = psi(self._psi_x)
        # the table as rows (x_j, slope_j, y_j) for `_psi_lookup`: one cache line per lookup
        # (np.interp's bisection over 320 kB of table was the largest cost of `advance`)
        slope = np.zeros(PSI_TABLE_POINTS)
        slope[:-1] = (self._psi_y[1:] - self._psi_y[:-1]) / (self._psi_x[1:] - self._psi_x[:-1])
        self._psi_rows: Array = np.ascontiguousarray(np.stack([self._psi_x, slope, self._psi_y], axis=1))
        # the choked plateau: the leading segments of slope 0.0 at psi(0) (`air_kernels.psi_at`
        # does not read their rows)
        plateau = (slope == 0.0) & (self._psi_y == self._psi_y[0])
        self._psi_flat = int(np.argmin(plateau)) if not plateau.all() else PSI_TABLE_POINTS
        self._n = n
        # `advance`'s one compiled call (`air_kernels.advance_air`) takes tables, one argument
        # each instead of one per array: per joint (J_* rows: the linkage's arrays, copied from
        # `transmissions`, the cylinder's, then the piston and moment arm of the last advance)
        tr = self.transmissions
        self._joint: Array = np.zeros((kernels.JOINT_ROWS, self.n_joints))
        self._joint[:kernels.J_X] = [tr.min_rad, tr.max_rad, tr._offset, tr.crank_m, tr._x0,
                                     tr._crank_k, self.a_ext, self.a_flex, self._force_atm]
        self._x: Array = self._joint[kernels.J_X]  # piston positions, m
        self._arm: Array = self._joint[kernels.J_ARM]  # moment arms, m
        self._k2_plus_1, self._two_k = tr._k2_plus_1, tr._two_k

        # the supply network (seed 7.1.1): main manifold node, one node per leg
        leg_names = [leg.name for leg in cfg.robot.legs]
        self.leg_names = tuple(leg_names)
        n_legs = len(leg_names)
        self._n_legs = n_legs
        joint_leg = [leg_names.index(j.leg) for j in joints]
        self.chamber_leg = np.array(joint_leg + joint_leg, dtype=np.intp)  # chamber c -> leg
        self.branch_factor = branch_factors(n_legs, pc.manifold_spread, pc.seed)
        self.main_line = pc.supply_line_cda_m2 > 0.0
        self.branch_lines = pc.manifold_line_cda_m2 > 0.0
        self.network = self.main_line or self.branch_lines
        self.branch_cda: Array = pc.manifold_line_cda_m2 * np.array(self.branch_factor)
        self._leg_sum: Array = (np.arange(n_legs)[:, None] == self.chamber_leg[None, :]).astype(float)
        # node stiffness (1/s): the choked pressure rate per Pa of the node through all its lines
        rate = 0.0
        k_choked = math.sqrt(self.rt) * _CHOKED
        if self.branch_lines:
            leg_cda = self.branch_cda + self._leg_sum @ self.inlet_cda
            rate = max(rate, float(np.max(leg_cda)) * k_choked / pc.manifold_volume_m3)
        if self.main_line:
            down = float(np.sum(self.branch_cda)) if self.branch_lines else float(np.sum(self.inlet_cda))
            rate = max(rate, (pc.supply_line_cda_m2 + down) * k_choked / pc.main_manifold_volume_m3)
        self._node_rate = rate
        self._c_in_net: Array = self.inlet_cda * inv  # * p_up (the chamber's manifold)
        self._k_main = math.sqrt(self.rt) * pc.supply_line_cda_m2 / pc.main_manifold_volume_m3
        self._k_branch: Array = math.sqrt(self.rt) * self.branch_cda / pc.manifold_volume_m3
        self._leg_to_main = pc.manifold_volume_m3 / pc.main_manifold_volume_m3
        # draw of chamber c's inflow on its node: dp_node = -dp_chamber V_c / V_node
        node_volume = pc.manifold_volume_m3 if self.branch_lines else pc.main_manifold_volume_m3
        self._inv_node_volume = 1.0 / node_volume
        self.p_main = self.p_supply
        self.p_leg: Array = np.full(n_legs, self.p_supply)

        # preallocated work arrays (advance allocates only what it returns)
        m = 2 * n + n_legs + 1
        self._pr: Array = np.zeros(m)  # entries a configuration does not use stay 0
        self._psi: Array = np.empty(m)
        self._psi_scale = float(PSI_TABLE_POINTS - 1)
        self._buf: Array = np.empty((8, n))
        # per chamber: the state (C_* rows; the named arrays are views of them, updated in
        # place, never rebound), then the constants (K_* rows)
        self._chamber: Array = np.zeros((kernels.CHAMBER_ROWS, n))
        self._chamber[kernels.K_VOL_X:] = [self._vol_x.ravel(), self._vol_0.ravel(), self._c_in,
                                           self._c_out]
        self.p: Array = self._chamber[kernels.C_P]  # absolute
        self.volume: Array = self._chamber[kernels.C_VOLUME]
        self.open_at_edge: Array = self._chamber[kernels.C_OPEN_AT_EDGE]  # 1.0 / 0.0 per valve
        self.change_tick: Array = self._chamber[kernels.C_CHANGE_TICK]  # of the pending APT change
        self.change_tick.fill(math.inf)  # (the effective tick)
        self.acc_open: Array = self._chamber[kernels.C_ACC_OPEN]  # open ticks since the last advance
        self.acc_from: Array = self._chamber[kernels.C_ACC_FROM]  # the tick acc_open is counted to
        self.open_fraction: Array = self._chamber[kernels.C_OPEN_FRACTION]  # of the last advance
        self._out: Array = np.zeros((2, self.n_joints))  # (force, torque) of the last advance
        self._scalars: Array = np.zeros(kernels.SCALARS)  # `advance_air`'s constants (S_*)
        self._scalars[[kernels.S_K2_PLUS_1, kernels.S_TWO_K, kernels.S_TICK_S, kernels.S_RT,
                       kernels.S_SUBSTEPS, kernels.S_P_LO, kernels.S_P_HI, kernels.S_PSI_SCALE,
                       kernels.S_PSI_FLAT, kernels.S_DAMPING, kernels.S_DIRECT]] = [
            self._k2_plus_1, self._two_k, self.tick_s, self.rt, self.substeps, self.p_atm,
            self.p_supply, self._psi_scale, self._psi_flat, self.damping, not self.network]
        self._compile_kernels()
        self.reset()

    def _compile_kernels(self) -> None:
        """Call every compiled kernel once, on scratch copies of this model's own arrays (the
        types the tick path passes), so that numba compiles (or loads from its cache) here and
        not at the first tick: a compile takes seconds, and a real-time LLC whose plant
        compiled inside its first tick would fall that far behind."""
        p = np.full(self._n, self.p_atm)
        valves = self._valves.copy()
        valves[:kernels.VALVE_STATE_ROWS] = 0.0
        valves[kernels.CHANGE_TIME] = math.inf
        chamber = self._chamber.copy()
        chamber[kernels.C_P] = self.p_atm
        chamber[kernels.C_VOLUME] = 1.0
        chamber[kernels.C_CHANGE_TICK] = math.inf
        edges = np.array([[0, 1, 1]], dtype=np.int64)
        kernels.pending_valve_edges(edges, 1, self._chamber_of, valves, chamber)
        joints = np.zeros(self.n_joints)
        q = self.transmissions.mid_rad.copy()
        scalars = self._scalars.copy()
        for direct in (1.0, 0.0):  # the network's path too (geometry, pistons, fractions)
            scalars[kernels.S_DIRECT] = direct
            kernels.advance_air(edges, 0, self._chamber_of, valves, q, joints.copy(), 8, 8,
                                self._joint.copy(), chamber, self._psi_rows, scalars,
                                np.empty((2, self.n_joints)))
        kernels.damped_joint_torques(p, self.a_ext, self.a_flex, self._force_atm, joints, 1.0,
                                     joints.copy(), joints.copy(), joints.copy())
        kernels.psi_lookup(self._pr, self._psi, self._psi_rows, self._psi_scale, self._psi_flat)

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Pneumatics:
        return cls(cfg)

    def reset(self, joint_angles: Array | None = None) -> None:
        """Tick 0: valves cold and shut, chambers vented, pistons at `joint_angles` (mid-range
        if not given), the supply network charged to supply."""
        self.tick = 0
        self.mask = 0
        self._n_edges = 0
        self._valve_state.fill(0.0)  # cold, de-energized and shut at tick 0
        self._valve_state[kernels.CHANGE_TIME] = math.inf
        self._edge_floor = 0
        q = self.transmissions.mid_rad if joint_angles is None else np.asarray(joint_angles, float)
        kernels.chamber_volumes(self.transmissions.piston_position(q), self._vol_x, self._vol_0,
                                self.volume)
        self.p.fill(self.p_atm)
        self.p_main = self.p_supply
        self.p_leg.fill(self.p_supply)
        self.open_at_edge[:] = 0.0
        self.change_tick[:] = math.inf
        self.acc_open[:] = 0.0
        self.acc_from[:] = 0.0
        self.open_fraction[:] = 0.0
        self._out[:] = 0.0

    def _psi_lookup(self, k: int) -> Array:
        """psi of self._pr[:k] into self._psi[:k] (`air_kernels.psi_at`: np.interp on the
        table to the bit, pr >= 0; above 1 psi(1) = 0, np.interp's right value)."""
        out = self._psi[:k]
        kernels.psi_lookup(self._pr[:k], out, self._psi_rows, self._psi_scale, self._psi_flat)
        return out

    # ---- the tick path ----------------------------------------------------------------------
    def set_valves(self, tick: int, mask: int) -> None:
        """The commanded mask (bit k = valve k energized) from the start of `tick` on."""
        changed = (mask ^ self.mask) & self._valve_bits
        if not changed:
            return
        if tick < self._edge_floor:
            raise ValueError(f"valve mask at tick {tick} is before tick {self._edge_floor}")
        self.mask = mask
        self._edge_floor = tick
        n = self._n_edges
        if n == EDGE_QUEUE:
            self._apply_edges()
            n = 0
        words, k = self._edge_words, 3 * n  # row n of the queue, for `advance` (or `_apply_edges`)
        words[k] = tick
        words[k + 1] = mask
        words[k + 2] = changed
        self._n_edges = n + 1

    def _apply_edges(self) -> None:
        """The queued valve edges into the valve and chamber state (`advance` does it itself)."""
        if self._n_edges:
            kernels.pending_valve_edges(self._edges, self._n_edges, self._chamber_of, self._valves,
                                        self._chamber)
            self._n_edges = 0

    def advance(self, to_tick: int, joint_angles: Array, joint_velocities: Array,
                out: Array | None = None) -> Array:
        """Advance the air from the last call to `to_tick` with the joints at `joint_angles`
        (rad) moving at `joint_velocities` (rad/s); returns the joint torques (N m, 24) at
        `to_tick`, to be applied over the next mechanics step: a new array, or row 1 of `out`
        if given (a C-contiguous (2, 24) float64 array, the caller's, which row 0 gets the
        forces in: the plant's tick path, no allocation)."""
        t0 = self.tick
        span = to_tick - t0
        if span < 0:
            raise ValueError(f"advance to tick {to_tick} is before tick {t0}")
        q = np.ascontiguousarray(joint_angles, np.float64)  # (the same array if it is one)
        qd = np.ascontiguousarray(joint_velocities, np.float64)
        if out is None:
            out = np.empty((2, self.n_joints))  # force, torque: the caller keeps them
        # the queued valve edges, the linkage, the pistons, the open fractions and (no network)
        # the integration and the torques: one compiled call (`air_kernels.advance_air` says why)
        kernels.advance_air(self._edges, self._n_edges, self._chamber_of, self._valves, q, qd,
                            span, to_tick, self._joint, self._chamber, self._psi_rows,
                            self._scalars, out)
        self._n_edges = 0
        self._out = out  # `force` and `torque` read it (a view each only when asked)
        torque: Array = out[1]
        if self.network:
            if span > 0:
                self._integrate_network(span, self.open_fraction, self.volume)
            kernels.damped_joint_torques(self.p, self.a_ext, self.a_flex, self._force_atm, self._arm,
                                         self.damping, qd, out[0], torque)
        self.tick = to_tick
        if to_tick > self._edge_floor:
            self._edge_floor = to_tick
        if self._friction:
            torque -= self.friction_n * self._arm * np.tanh(qd / self.friction_v)
        return torque

    @property
    def force(self) -> Array:
        """Net cylinder force per joint (N, positive extends) at the last `advance` (a view)."""
        force: Array = self._out[0]
        return force

    @property
    def torque(self) -> Array:
        """Joint torque (N m) at the last `advance`, as it returned it (a view)."""
        torque: Array = self._out[1]
        return torque

    def _integrate_network(self, span: int, f: Array, volume: Array) -> None:
        """As `air_kernels.integrate_direct`, each valve fed from its leg's manifold (dp = R T / V
        dm there too, the chambers' inflow taken out of it) and the nodes integrated alongside,
        in more substeps if a node is stiff (NODE_STEP_MAX)."""
        p, p_lo, p_hi, buf, n, legs = self.p, self.p_atm, self.p_supply, self._buf, self._n, self._n_legs
        dt = span * self.tick_s
        steps = max(self.substeps, math.ceil(dt * self._node_rate / NODE_STEP_MAX))
        h = dt / steps
        g = np.divide(h * self.rt, volume, out=buf[1])
        a_in = np.multiply(f, g, out=buf[2])
        a_in *= self._c_in_net  # dp per unit psi and Pa of p_up, filling
        a_out = np.subtract(1.0, f, out=buf[3])
        a_out *= g
        a_out *= self._c_out  # dp per unit psi and Pa of p_up, venting
        draw = np.multiply(volume, self._inv_node_volume, out=buf[6])  # node dp per chamber dp
        k_branch = h * self._k_branch  # leg dp per unit psi and Pa of p_up
        k_main_ps = h * self._k_main * p_hi
        i_main = 2 * n + legs
        k = i_main + 1
        pr, psi_ = self._pr, self._psi
        pr_in, pr_out, pr_leg = pr[:n], pr[n : 2 * n], pr[2 * n : i_main]
        psi_in, psi_out, psi_leg = psi_[:n], psi_[n : 2 * n], psi_[2 * n : i_main]
        t_in, t_out, up, mass = buf[4], buf[5], buf[7], buf[0]
        p_leg, p_main, chamber_leg, leg_sum = self.p_leg, self.p_main, self.chamber_leg, self._leg_sum
        branches, main, leg_to_main = self.branch_lines, self.main_line, self._leg_to_main
        branch = np.empty(legs)
        for _ in range(steps):
            if branches:
                p_leg.take(chamber_leg, out=up)
                np.divide(p, up, out=pr_in)
                np.divide(p_leg, p_main, out=pr_leg)
            else:
                up.fill(p_main)
                np.multiply(p, 1.0 / p_main, out=pr_in)
            np.divide(p_lo, p, out=pr_out)
            pr[i_main] = p_main / p_hi
            self._psi_lookup(k)
            np.multiply(a_in, psi_in, out=t_in)
            t_in *= up  # the chambers' dp from filling
            np.multiply(a_out, psi_out, out=t_out)
            t_out *= p
            np.multiply(t_in, draw, out=mass)  # the nodes' dp from it
            if branches:
                np.multiply(k_branch, psi_leg, out=branch)
                branch *= p_main  # the legs' dp from their branch lines
                branch_out = float(branch.sum()) * leg_to_main
                branch -= leg_sum.dot(mass)
                p_leg += branch
                np.minimum(np.maximum(p_leg, p_lo, out=p_leg), p_hi, out=p_leg)
            else:
                branch_out = float(mass.sum())
            if main:
                p_main += k_main_ps * float(psi_[i_main]) - branch_out
                p_main = min(max(p_main, p_lo), p_hi)
            t_in -= t_out
            p += t_in
            np.minimum(np.maximum(p, p_lo, out=p), p_hi, out=p)
        self.p_main = p_main
        if not branches:
            p_leg.fill(p_main)

    # ---- truth (not the tick path) ------------------------------------------------------------
    def chamber_pressures_pa(self) -> Array:
        """Gauge pressure (Pa) per chamber at the last `advance`: [j] joint j's extensor,
        [J + j] its flexor."""
        result: Array = self.p - self.p_atm
        return result

    def manifold_pressures_pa(self) -> Array:
        """Gauge pressure (Pa) of the supply network at the last `advance`: [0] the main
        manifold, [1 + l] leg l's manifold (legs in config order). Supply when ideal."""
        result: Array = np.concatenate([[self.p_main], self.p_leg]) - self.p_atm
        return result

    def air_mass_kg(self) -> Array:
        """Air mass per chamber (kg), chamber order as `chamber_pressures_pa`."""
        result: Array = self.p * self.volume / self.rt
        return result

    def joint_pressures_pa(self, out: Array | None = None) -> Array:
        """(24, 2) gauge pressures, columns extensor and flexor; into `out` if given (a (24, 2)
        float64 array or view: the truth row, without the temporaries)."""
        if out is None:
            return self.chamber_pressures_pa().reshape(2, -1).T.copy()
        np.subtract(self.p.reshape(2, -1).T, self.p_atm, out=out)  # chamber_pressures_pa's
        return out

    def forces_n(self) -> Array:
        """Net cylinder force per joint (N, positive extends) at the last `advance`."""
        return self.force.copy()

    def torques_nm(self) -> Array:
        return self.torque.copy()

    def valve_energized(self) -> list[bool]:
        """The CPT per valve number."""
        self._apply_edges()
        return [bool(e) for e in self._valve_state[kernels.ENERGIZED]]

    def valve_open(self, tick: int) -> list[bool]:
        """The (tick-quantised) APT over `tick` per valve number (tick >= the last edge)."""
        self._apply_edges()
        state, out = self._valve_state, []
        for k, c in enumerate(self._chamber_of.tolist()):
            if c < 0:  # the model's APT at the tick's midpoint
                half = tick + 0.5
                out.append(bool(state[kernels.OPEN_AT_EDGE, k]) != (half >= state[kernels.CHANGE_TIME, k]))
            else:
                out.append(bool(self.open_at_edge[c]) != (tick >= self.change_tick[c]))
        return out

    def valve_currents(self, tick: int) -> list[float]:
        """The valve model's 'current' (0..1) per valve number at `tick`."""
        self._apply_edges()
        s, c = self._valve_state, self._valve_constants
        return [phase_current(float(tick), bool(s[kernels.ENERGIZED, k]), s[kernels.EDGE_TIME, k],
                              s[kernels.EDGE_CURRENT, k], c[kernels.TAU, k], c[kernels.RATE, k])
                for k in range(self.n_valves)]
