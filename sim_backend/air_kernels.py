"""The air's tick path, compiled (numba): the valve edges, the open fractions, the chambers'
integration and the cylinder forces of `pneumatics.Pneumatics`, whose docstring is the model.

Why compiled: the air is 48 chambers of scalar arithmetic, and numpy on 48-element arrays pays
its call overhead (about 1 us a call, some 40 calls per millisecond of air) many times over the
arithmetic; the valve edges were a Python loop over the changed bits. Each kernel here does
exactly the floating-point operations the numpy code did, in the same order and with no fast-math
(no reassociation, no fused multiply-add), per chamber instead of per array: the same bits
(`tests/test_pneumatics.py` holds hashes and a reference trace recorded with the numpy code).

No I/O, no allocation: every array is the caller's, preallocated.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache
from kinematics.linkage import _geometry
from sim_backend.valve import switch_phase

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

# rows of the valve state array (`valve_edges`)
EDGE_TIME, EDGE_CURRENT, ENERGIZED, OPEN_AT_EDGE, CHANGE_TIME = range(5)
# rows of the valve constants array
TAU, RATE, THRESHOLD, LOG_SHUT, TIE = range(5)
VALVE_STATE_ROWS = 5  # the valves' table (`Pneumatics._valves`): the state rows, then the constants

# The tables `advance_air` takes (one argument each: see there), `Pneumatics`'s named arrays
# are views of their rows, updated in place, never rebound:
# the chambers' (`Pneumatics._chamber`): absolute pressure, volume, the valve's tick-quantised
# APT and the open ticks so far (see `valve_edges`), the open fraction of the last step; then
# constants: V = vol_x x + vol_0 (x: its joint's piston), the flow coefficients of the inlet
# (times supply) and of the exhaust
C_P, C_VOLUME, C_OPEN_AT_EDGE, C_CHANGE_TICK, C_ACC_OPEN, C_ACC_FROM, C_OPEN_FRACTION = range(7)
K_VOL_X, K_VOL_0, K_IN, K_OUT = range(7, 11)
CHAMBER_ROWS = 11
# the joints' (`Pneumatics._joint`): constants, the linkage (`kinematics.linkage._geometry`'s
# arrays) and the cylinder (`cylinder_torques`); then the piston position and moment arm of
# the last advance
J_MIN, J_MAX, J_OFFSET, J_CRANK, J_X0, J_CRANK_K, J_A_EXT, J_A_FLEX, J_FORCE_ATM = range(9)
J_X, J_ARM = 9, 10
JOINT_ROWS = 11
# `advance_air`'s scalars (`Pneumatics._scalars`), constants of the model, in one float array:
# the linkage's (`kinematics.linkage._geometry`), the tick (s), R T, the substeps, the
# pressure bounds (atmosphere, supply; absolute), the psi table's scale and plateau rows
# (`psi_at`), the joints' viscous damping, 1.0 if no supply network (the integration here)
S_K2_PLUS_1, S_TWO_K, S_TICK_S, S_RT, S_SUBSTEPS, S_P_LO, S_P_HI, S_PSI_SCALE, S_PSI_FLAT, \
    S_DAMPING, S_DIRECT = range(11)
SCALARS = 11


@njit(cache=True)
def psi_at(pr: float, rows: Array, scale: float, flat: int) -> float:
    """psi(pr) from its table of rows (x_j, slope_j, y_j) on a uniform grid: np.interp to the
    bit (the same segment, the same arithmetic), pr >= 0; above 1 the last row (psi(1) = 0).
    Rows below `flat` are the choked plateau, slope 0.0 and y = psi(0) (`Pneumatics` counts
    them): there (pr - x) * 0.0 + y is y to the bit, so the row is not read. Half the table
    and most venting lookups: in the plant the table's rows miss the cache."""
    last = rows.shape[0] - 1
    fj = pr * scale
    j = min(int(fj), last)  # truncates: the segment, or the next one if pr (N-1) rounded up onto it
    if j < flat:  # (the segment before, as below, is on the plateau too)
        plateau: float = rows[0, 2]
        return plateau
    if rows[j, 0] > pr:
        j = min(max(int(fj - 1.0), 0), last)
    value: float = (pr - rows[j, 0]) * rows[j, 1] + rows[j, 2]
    return value


@njit(cache=True)
def psi_lookup(pr: Array, out: Array, rows: Array, scale: float, flat: int) -> None:
    """`psi_at` over an array, into `out` (the supply network's numpy integration)."""
    for i in range(pr.shape[0]):
        out[i] = psi_at(pr[i], rows, scale, flat)


@njit(cache=True)
def valve_edges(tick: int, mask: int, changed: int, chamber_of: IntArray, state: Array,
                constants: Array, chamber: Array) -> None:
    """The CPT edges of `changed` (bit k: valve k) at `tick` to `mask`: each valve's model
    (`switch_phase`) and, for a valve feeding a chamber, its chamber's open ticks so far
    (`acc_open` up to `acc_from`) and its tick-quantised APT from here (`open_at_edge`,
    flipping at `change_tick`: the effective tick of the model's change); those are rows of
    `chamber` (C_*), one argument for four: each array argument costs the call ~0.07 us to
    dispatch, and this runs at every edge."""
    open_at_edge, change_tick = chamber[C_OPEN_AT_EDGE], chamber[C_CHANGE_TICK]
    acc_open, acc_from = chamber[C_ACC_OPEN], chamber[C_ACC_FROM]
    t = float(tick)
    for k in range(chamber_of.shape[0]):
        if not (changed >> k) & 1:
            continue
        c = chamber_of[k]
        if c >= 0:  # open time in [acc_from, tick) of the phase that ends now
            a, change = acc_from[c], change_tick[c]
            if open_at_edge[c]:
                acc_open[c] += max(0.0, min(change, t) - a)
            else:
                acc_open[c] += max(0.0, t - max(change, a))
            acc_from[c] = t
        on = (mask >> k) & 1 == 1
        current, is_open, change = switch_phase(
            t, on, state[EDGE_TIME, k], state[EDGE_CURRENT, k], state[OPEN_AT_EDGE, k] != 0.0,
            state[CHANGE_TIME, k], constants[TAU, k], constants[RATE, k], constants[THRESHOLD, k],
            constants[LOG_SHUT, k], constants[TIE, k])
        state[EDGE_TIME, k] = t
        state[EDGE_CURRENT, k] = current
        state[ENERGIZED, k] = 1.0 if on else 0.0
        state[OPEN_AT_EDGE, k] = 1.0 if is_open else 0.0
        state[CHANGE_TIME, k] = change
        if c < 0:
            continue
        eff = math.inf if change == math.inf else float(math.ceil(change - 0.5))
        if eff <= t:  # the new phase flips within this tick's first half
            open_at_edge[c] = 0.0 if is_open else 1.0
            change_tick[c] = math.inf
        else:
            open_at_edge[c] = 1.0 if is_open else 0.0
            change_tick[c] = eff


@njit(cache=True)
def pending_valve_edges(edges: IntArray, count: int, chamber_of: IntArray, valves: Array,
                        chamber: Array) -> None:
    """`valve_edges` for the first `count` rows (tick, mask, changed) of `edges`, in order:
    `Pneumatics.set_valves` queues the edges and the next `advance` takes them in its call.
    `valves`: the state rows, then the constants (VALVE_STATE_ROWS)."""
    state, constants = valves[:VALVE_STATE_ROWS], valves[VALVE_STATE_ROWS:]
    for e in range(count):
        valve_edges(edges[e, 0], edges[e, 1], edges[e, 2], chamber_of, state, constants, chamber)


@njit(cache=True)
def chamber_volumes(x: Array, vol_x: Array, vol_0: Array, volume: Array) -> None:
    """Each chamber's volume at the pistons' positions `x` (one per joint): extensors first,
    then flexors, volume = vol_x x + vol_0 (vol_x, vol_0: (2, joints))."""
    n = x.shape[0]
    for side in range(2):
        for j in range(n):
            volume[side * n + j] = vol_x[side, j] * x[j] + vol_0[side, j]


@njit(cache=True)
def compress(p: Array, old_volume: Array, volume: Array, p_lo: float, p_hi: float) -> None:
    """The volume change at fixed mass (isothermal), clamped to [p_lo, p_hi] (`advance_air`
    does it per chamber, `move_pistons_in_place`; this is its reference in the tests)."""
    for i in range(p.shape[0]):
        p[i] = min(max(p[i] * (old_volume[i] / volume[i]), p_lo), p_hi)


@njit(cache=True)
def open_fractions(span: int, end: float, open_at_edge: Array, change_tick: Array,
                   acc_open: Array, acc_from: Array, f: Array) -> None:
    """Each chamber's open fraction of the step ending at tick `end`: the open ticks of its
    current phase in [acc_from, end) (a change already behind acc_from clips to it) plus those
    counted before (`acc_open`), over `span`; all whole ticks, so exact. Resets the counts."""
    inv_span = 1.0 / span
    for i in range(f.shape[0]):
        a = acc_from[i]
        c = min(max(change_tick[i], a), end)
        rest = c - a if open_at_edge[i] > 0.0 else end - c
        f[i] = (acc_open[i] + rest) * inv_span
        acc_open[i] = 0.0
        acc_from[i] = end


@njit(cache=True)
def integrate_direct(p: Array, f: Array, volume: Array, g_scale: float, substeps: int,
                     c_in: Array, c_out: Array, p_lo: float, p_hi: float, rows: Array,
                     scale: float, flat: int) -> None:
    """`substeps` explicit steps on each chamber's p at fixed volume, every valve fed at supply
    (`Pneumatics._integrate`'s model): dp = f g c_in psi(p / p_s) + (f - 1) g c_out psi(p_atm / p) p,
    g = g_scale / V, clamped to [p_lo, p_hi] after each step."""
    n = p.shape[0]
    inv_ps = 1.0 / p_hi
    a_in, a_out = np.empty(n), np.empty(n)
    for i in range(n):
        g = g_scale / volume[i]
        a_in[i] = f[i] * g * c_in[i]  # dp per unit psi, filling (p_up = supply)
        a_out[i] = (f[i] - 1.0) * g * c_out[i]  # minus dp per unit psi and Pa of p_up, venting
    # Substep by substep over all the chambers (each chamber's operations in its own order, so
    # the same bits as chamber by chamber): a chamber's lookups depend on its previous
    # substep, the chambers' do not on each other, so their cache misses overlap. The table is
    # 480 kB and the lookups land all over it: in the plant, among the rest of the run, they
    # miss and were most of the cost of `advance`.
    # A valve open (f = 1) or shut (f = 0) the whole step, as most are in most steps, has a
    # coefficient of exactly +0.0 on one side, and +0.0 times psi (finite, >= 0) times p is
    # +0.0: that side's lookup is skipped, not its value.
    for _ in range(substeps):
        for i in range(n):
            pi = p[i]
            ai, ao = a_in[i], a_out[i]
            dp_in = ai * psi_at(pi * inv_ps, rows, scale, flat) if ai != 0.0 else 0.0
            dp_out = ao * psi_at(p_lo / pi, rows, scale, flat) * pi if ao != 0.0 else 0.0
            p[i] = min(max(pi + (dp_in + dp_out), p_lo), p_hi)


@njit(cache=True)
def cylinder_torques(p: Array, a_ext: Array, a_flex: Array, force_atm: Array, arm: Array,
                     force: Array, torque: Array) -> None:
    """F = p_ext A_ext - p_flex A_flex - p_atm (A_ext - A_flex) per joint (gauge exact), and
    torque = F r(q)."""
    n = force.shape[0]
    for j in range(n):
        fj = p[j] * a_ext[j] - p[n + j] * a_flex[j] - force_atm[j]
        force[j] = fj
        torque[j] = fj * arm[j]


@njit(cache=True)
def damped_joint_torques(p: Array, a_ext: Array, a_flex: Array, force_atm: Array, arm: Array,
                         damping: float, qd: Array, force: Array, torque: Array) -> None:
    """`cylinder_torques`, less the joints' viscous damping if there is any: torque - damping qd,
    numpy's operations in its order (so the same bits as the array expression it replaces)."""
    cylinder_torques(p, a_ext, a_flex, force_atm, arm, force, torque)
    if damping:
        for j in range(torque.shape[0]):
            torque[j] = torque[j] - damping * qd[j]


@njit(cache=True)
def move_pistons_in_place(x: Array, vol_x: Array, vol_0: Array, volume: Array, p: Array,
                          p_lo: float, p_hi: float) -> None:
    """`chamber_volumes` then `compress` per chamber, into `volume` itself (vol_x, vol_0: one
    per chamber, extensors first): each chamber's new volume needs only its old one, so no
    second volume array; the same operations, so the same bits."""
    n = x.shape[0]
    for side in range(2):
        for j in range(n):
            c = side * n + j
            new = vol_x[c] * x[j] + vol_0[c]
            p[c] = min(max(p[c] * (volume[c] / new), p_lo), p_hi)
            volume[c] = new


@njit(cache=True)
def advance_air(edges: IntArray, n_edges: int, chamber_of: IntArray, valves: Array, q: Array,
                qd: Array, span: int, to_tick: int, joint: Array, chamber: Array, rows: Array,
                scalars: Array, out: Array) -> None:
    """One `Pneumatics.advance` in one call: the valve edges queued since the last call
    (`pending_valve_edges`), the linkage (`_geometry` into `joint` rows J_X, J_ARM), the pistons
    moved (`move_pistons_in_place`), and if `span` > 0 the open fractions (`open_fractions`) of
    the step ending at `to_tick`; then, without a supply network (`scalars[S_DIRECT]`), the
    chambers' integration (`integrate_direct`) and the cylinder torques (`damped_joint_torques`
    into `out` rows force, torque). With one the caller integrates the network and the torques.

    Why one call: dispatching an njit call costs ~0.15 us plus ~0.07 us per argument (in the
    plant, among the rest of the run, two to three times that: 3.3 us for a call of 25
    arguments that does nothing), and the five kernels of an `advance` took some 45 arguments
    and as many attribute loads, and every valve edge (about four calls a millisecond) one
    call more; packed into tables (`valves`, `joint`: J_* rows, `chamber`: C_* and K_* rows,
    the model's scalars: S_*) they are a dozen, once a millisecond. Each stage is the kernel it
    replaces, called on the rows, with the scalars the Python code computed, computed the same
    way (`g_scale`: span tick_s / substeps R T, left to right), in the same order: the same bits
    (`tests/test_pneumatics.py` checks it against the kernels one by one)."""
    p_lo, p_hi = scalars[S_P_LO], scalars[S_P_HI]
    pending_valve_edges(edges, n_edges, chamber_of, valves, chamber)
    x, arm = joint[J_X], joint[J_ARM]
    _geometry(q, joint[J_MIN], joint[J_MAX], joint[J_OFFSET], scalars[S_K2_PLUS_1],
              scalars[S_TWO_K], joint[J_CRANK], joint[J_X0], joint[J_CRANK_K], x, arm)
    p, volume, f = chamber[C_P], chamber[C_VOLUME], chamber[C_OPEN_FRACTION]
    move_pistons_in_place(x, chamber[K_VOL_X], chamber[K_VOL_0], volume, p, p_lo, p_hi)
    if span > 0:
        open_fractions(span, float(to_tick), chamber[C_OPEN_AT_EDGE], chamber[C_CHANGE_TICK],
                       chamber[C_ACC_OPEN], chamber[C_ACC_FROM], f)
    if scalars[S_DIRECT] == 0.0:
        return
    substeps = int(scalars[S_SUBSTEPS])
    if span > 0:
        g_scale = span * scalars[S_TICK_S] / scalars[S_SUBSTEPS] * scalars[S_RT]
        integrate_direct(p, f, volume, g_scale, substeps, chamber[K_IN], chamber[K_OUT], p_lo,
                         p_hi, rows, scalars[S_PSI_SCALE], int(scalars[S_PSI_FLAT]))
    damped_joint_torques(p, joint[J_A_EXT], joint[J_A_FLEX], joint[J_FORCE_ATM], arm,
                         scalars[S_DAMPING], qd, out[0], out[1])
