"""Minimum actuator strain energy inverse kinematics of Robot 3's legs (seed sections 5.3-5.5).

A leg (`LegModel`) is one leg of `kinematics.legs.LegKinematics` (foot centre in the body
frame, m, from the leg's own joint angles in chain order) with its config joint limits
(`min_rad`/`max_rad`), the springs' unloaded angles at the midranges q_mr, and the joint
stiffnesses scaled by joint range (section 5.5, `equilibrium.range_stiffness`). Front legs
have 5 joints, middle legs 4 (both redundant, M = 3), rear legs 3 (not redundant).

- `quasi_static(leg, target, q0)`: the seed's quasi-static method with joint limits. Phase 1
  simulates Eqs. (37)-(40) from q0 (default q_mr): C_j qdot = J^T F - K_j dq with the foot
  pulled by F = t K_t (p_d - p) (Eq. 39), joints stopped at their limits (Eq. 40). Each step
  is implicit (backward) Euler on the system linearised at the step's start, so large steps
  are stable as t K_t grows. Once the foot is within `sim_tol_m` of the target, phase 2 solves
  Eqs. (25)-(26) exactly (Newton on [K_f - Gamma_ff, -J_f^T; J_f, 0], joints the simulation
  left at a limit held there) from where the simulation stopped, to `tol_m`. A joint held at
  a limit whose generalised force points back inside is released and phase 2 repeats.
- `mmp(leg, target)`: the exact MMP method (Eqs. 46-51, Mussa-Ivaldi and Hogan) from the
  unloaded position (F = 0) along the straight foot path to the target: F from Eq. (51),
  Gamma from Eq. (47), J* from Eq. (46), q += J* dp (Eq. 49), then (with `correct`) a Newton
  correction of each step back onto Eqs. (25)-(26). Like the seed's, it ignores joint limits
  (section 5.8); the solution says whether it is within them.
- rear legs: `closed_form_rear` (beta from the foot's x-z direction, then the planar
  two-link solution); both methods use it for 3-joint legs.

`solve_quasi_static` / `solve_mmp` return just q (and raise `IKError` when the target was
not reached).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from hlc.ik import compiled
from hlc.ik.equilibrium import Array, equilibrium_residual, foot_force, gamma, mmp_pinv, range_stiffness
from kinematics.geometry import FEMUR_OFFSET_RAD, leg_geometry, side_of

if TYPE_CHECKING:
    from config.schema import RobotConfig
    from kinematics.legs import LegKinematics


BoolArray = npt.NDArray[np.bool_]


class IKError(RuntimeError):
    """The target was not reached."""


@dataclass(frozen=True)
class LegModel:
    """One leg of `kin` with its joint limits, midranges and range-scaled stiffnesses."""

    kin: LegKinematics
    name: str
    kinds: tuple[str, ...]
    lower: Array
    upper: Array
    k: Array = field(repr=False)
    c: Array = field(repr=False)  # the diagonal of C_j

    @classmethod
    def of(cls, kin: LegKinematics, robot: RobotConfig, leg: str, k_ref: float = 1.0) -> LegModel:
        i = kin.leg_index(leg)
        joints = [robot.joints[j] for j in kin.joint_index[i]]
        lower = np.array([j.min_rad for j in joints], dtype=np.float64)
        upper = np.array([j.max_rad for j in joints], dtype=np.float64)
        k = range_stiffness(lower, upper, k_ref)
        return cls(kin, leg, kin.kinds[i], lower, upper, k, np.ones_like(k))

    @property
    def n(self) -> int:
        return len(self.kinds)

    @property
    def redundant(self) -> bool:
        return self.n > 3

    @property
    def q_mr(self) -> Array:
        return np.asarray((self.lower + self.upper) / 2.0, dtype=np.float64)

    def fk(self, q: npt.ArrayLike) -> Array:
        return self.kin.forward(self.name, q)

    @cached_property
    def chain_arrays(self) -> tuple[npt.NDArray[np.int64], Array]:
        """(slots, geom): this leg's chain for the compiled solves (`hlc.ik.compiled`)."""
        slots, geom = self.kin.chain_constants(self.name)
        return np.array(slots, dtype=np.int64), np.array(geom, dtype=np.float64)

    def jacobian(self, q: npt.ArrayLike) -> Array:
        return self.kin.jacobian(self.name, q)

    def batch(self, q: npt.ArrayLike) -> tuple[Array, Array]:
        """Feet (P, 3) and Jacobians (P, 3, n) at P configurations (P, n), vectorised."""
        return self.kin.batch(self.name, q)

    def hessian(self, q: npt.ArrayLike, h: float = 1e-5) -> Array:
        """(3, n, n): d^2 p_k / dq_i dq_l by central differences of the analytic Jacobian."""
        q = np.asarray(q, dtype=np.float64)
        out = np.empty((3, self.n, self.n))
        for ell in range(self.n):
            e = np.zeros(self.n)
            e[ell] = h
            out[:, :, ell] = (self.jacobian(q + e) - self.jacobian(q - e)) / (2.0 * h)
        return np.asarray((out + out.transpose(0, 2, 1)) / 2.0, dtype=np.float64)

    def within(self, q: npt.ArrayLike, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=np.float64)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def strain_energy(self, q: npt.ArrayLike) -> float:
        d = np.asarray(q, dtype=np.float64) - self.q_mr
        return float(0.5 * np.sum(self.k * d * d))


def leg_models(robot: RobotConfig, k_ref: float = 1.0) -> dict[str, LegModel]:
    """A `LegModel` for every leg of the config's joint table, in config order."""
    from kinematics.legs import LegKinematics

    kin = LegKinematics(robot)
    return {leg: LegModel.of(kin, robot, leg, k_ref) for leg in kin.legs}


@dataclass(frozen=True)
class IKSolution:
    q: Array
    foot: Array
    error_m: float  # |p(q) - target|
    converged: bool
    method: str
    force: Array  # the foot force F of the equilibrium (Eq. 51 over the free joints), N
    at_limit: tuple[bool, ...]  # held at a joint limit
    equilibrium_residual: float  # Eq. (25) over the free joints, N m
    within_limits: bool
    iterations: int


def _solution(leg: LegModel, q: Array, target: Array, tol: float, method: str, held: BoolArray,
              iterations: int) -> IKSolution:
    foot = leg.fk(q)
    err = float(np.linalg.norm(foot - target))
    jac = leg.jacobian(q)
    free = ~held
    dq = q - leg.q_mr
    if free.sum() >= 3:
        jf = jac[:, free]
        force = np.linalg.solve(jf @ jf.T, jf @ (leg.k * dq)[free])
    else:
        force = np.zeros(3)
    return IKSolution(q=q, foot=foot, error_m=err, converged=err <= tol, method=method,
                      force=np.asarray(force, dtype=np.float64), at_limit=tuple(bool(h) for h in held),
                      equilibrium_residual=equilibrium_residual(jac, leg.k, dq, free),
                      within_limits=leg.within(q), iterations=iterations)


# ---- rear legs: closed form ------------------------------------------------------------------
def closed_form_rear(leg: LegModel, target: npt.ArrayLike) -> list[Array]:
    """Every (bc_beta, ctf, ft) in (-pi, pi]^3 that puts a rear leg's foot at `target`
    (kinematics.legs: p = shoulder + Ry(beta) (0, side u, h - coxa), u and h the femur-tibia
    plane's reach and height), unfiltered by the joint limits."""
    if leg.kinds != ("bc_beta", "ctf", "ft"):
        raise ValueError(f"leg {leg.name}: closed form needs (bc_beta, ctf, ft), has {leg.kinds}")
    g = leg_geometry(leg.name)
    s = side_of(leg.name)
    x, y, z = np.asarray(target, dtype=np.float64) - np.array([g.shoulder_x_m, s * g.shoulder_y_m, 0.0])
    u = s * y
    r = math.hypot(x, z)
    out: list[Array] = []
    for w, beta in ((-r, math.atan2(-x, -z)), (r, math.atan2(x, z))):
        h = w + g.coxa_m
        d2 = u * u + h * h
        cos_ft = (d2 - g.femur_m**2 - g.tibia_m**2) / (2.0 * g.femur_m * g.tibia_m)
        if abs(cos_ft) > 1.0 + 1e-12:
            continue
        for ft in {math.acos(max(-1.0, min(1.0, cos_ft))), -math.acos(max(-1.0, min(1.0, cos_ft)))}:
            # femur elevation e: (u, h) = femur (ce, se) + tibia (cos(e - ft), sin(e - ft))
            a = g.femur_m + g.tibia_m * math.cos(ft)
            b = g.tibia_m * math.sin(ft)
            e = math.atan2(h, u) + math.atan2(b, a)
            ctf = math.remainder(e + FEMUR_OFFSET_RAD, 2 * math.pi)
            out.append(np.array([beta, ctf, ft]))
    return out


def _rear(leg: LegModel, target: Array, q0: Array, tol: float, method: str) -> IKSolution:
    cands = [q for q in closed_form_rear(leg, target) if leg.within(q)]
    held = np.zeros(leg.n, dtype=bool)
    if not cands:
        q = np.clip(_newton_position(leg, target, q0, np.ones(leg.n, dtype=bool)), leg.lower, leg.upper)
        return _solution(leg, q, target, tol, method, held, 0)
    q = min(cands, key=lambda c: float(np.linalg.norm(c - q0)))
    return _solution(leg, q, target, tol, method, held, 0)


# ---- Newton on Eqs. (25)-(26) ------------------------------------------------------------------
def _newton_position(leg: LegModel, target: Array, q: Array, free: BoolArray, iters: int = 30) -> Array:
    """Least-squares Newton on p(q) = target over the free joints (no redundancy to resolve)."""
    q = q.copy()
    for _ in range(iters):
        e = target - leg.fk(q)
        if np.linalg.norm(e) < 1e-13:
            break
        jf = leg.jacobian(q)[:, free]
        q[free] += np.linalg.lstsq(jf, e, rcond=None)[0]
    return q


def newton_equilibrium(leg: LegModel, target: Array, q: Array, force: Array, free: BoolArray,
                       tol: float, iters: int = 40, max_step: float = 0.2) -> tuple[Array, Array, int]:
    """Solve K_f dq_f = J_f^T F (Eq. 25 over the free joints) and p(q) = target (Eq. 26) for
    (q_f, F): `newton_equilibrium_reference`, compiled (`hlc.ik.compiled.newton_equilibrium`,
    held to it within 1e-9 rad by tests/test_ik_compiled.py). Every offline method (quasi-static,
    MMP, the tables) solves through it: in numpy one solve is a few hundred calls on arrays of
    three to eight elements. A diverged solve gives a non-finite q (numpy's raised)."""
    slots, geom = leg.chain_arrays
    q_out, f_out, n = compiled.newton_equilibrium(
        np.asarray(q, dtype=np.float64), np.asarray(force, dtype=np.float64), slots, geom, leg.k,
        leg.q_mr, np.asarray(target, dtype=np.float64), np.asarray(free, dtype=np.bool_), tol, iters,
        max_step)
    return q_out, f_out, int(n)


def newton_equilibrium_reference(leg: LegModel, target: Array, q: Array, force: Array,
                                 free: BoolArray, tol: float, iters: int = 40,
                                 max_step: float = 0.2) -> tuple[Array, Array, int]:
    """`newton_equilibrium` in numpy, with the Jacobian [[K_f - Gamma_ff, -J_f^T], [J_f, 0]]:
    the reference the compiled solve is held to."""
    q, force = q.copy(), force.copy()
    nf = int(free.sum())
    if nf <= 3:
        return _newton_position(leg, target, q, free), force, 0
    kf = leg.k[free]
    n = 0
    for n in range(1, iters + 1):  # noqa: B007
        jac = leg.jacobian(q)
        jf = jac[:, free]
        r1 = kf * (q - leg.q_mr)[free] - jf.T @ force
        r2 = leg.fk(q) - target
        if np.linalg.norm(r2) < tol * 1e-3 and np.linalg.norm(r1) < 1e-12 * (1.0 + float(np.max(kf))):
            break
        gam = gamma(leg.hessian(q), force)[np.ix_(free, free)]
        a = np.zeros((nf + 3, nf + 3))
        a[:nf, :nf] = np.diag(kf) - gam
        a[:nf, nf:] = -jf.T
        a[nf:, :nf] = jf
        step = np.linalg.lstsq(a, -np.concatenate([r1, r2]), rcond=None)[0]
        dq = step[:nf]
        scale = min(1.0, max_step / max(float(np.max(np.abs(dq))), 1e-300))
        q[free] += scale * dq
        force = force + scale * step[nf:]
    return q, force, n


# ---- the quasi-static method (Eqs. 37-40) -------------------------------------------------------
def quasi_static(leg: LegModel, target: npt.ArrayLike, q0: npt.ArrayLike | None = None, *,
                 kt: float = 2e3, dt: float = 0.02, t_max: float = 200.0, sim_tol_m: float = 1e-4,
                 tol_m: float = 1e-7, retry: bool = True) -> IKSolution:
    """The quasi-static method with joint limits (see the module doc). `kt` is K_t of Eq. (39)
    (N/m per s, isotropic), `dt` the simulation step (s), `t_max` its end; C_j = identity
    (N m s/rad), K_j from `leg.k` (N m/rad). With `retry`, a run that misses the target is
    repeated once from the MMP solution clipped into the joint range."""
    p_d = np.asarray(target, dtype=np.float64)
    q = np.clip(leg.q_mr if q0 is None else np.asarray(q0, dtype=np.float64), leg.lower, leg.upper)
    if not leg.redundant:
        return _rear(leg, p_d, q, tol_m, "quasi-static")
    lo, hi = leg.lower, leg.upper
    # phase 1, the simulation (compiled: ten thousand steps of 5 x 5 algebra at most)
    slots, geom = leg.chain_arrays
    q, force, steps = compiled.quasi_static_run(q, p_d, slots, geom, leg.k, leg.c, leg.q_mr, lo, hi,
                                                float(kt), float(dt), float(t_max), float(sim_tol_m))
    q, held, n = _exact_with_limits(leg, p_d, q, force, tol_m)
    sol = _solution(leg, q, p_d, tol_m * 10, "quasi-static", held, steps + n)
    if not sol.converged and retry:
        # the simulation stalled against the limits (the method's known failure, section 5.5):
        # start it again from the limit-free MMP solution pulled into the range
        free = mmp(leg, p_d, tol_m=tol_m)
        if free.converged:
            again = quasi_static(leg, p_d, np.clip(free.q, lo, hi), kt=kt, dt=dt, t_max=t_max,
                                 sim_tol_m=sim_tol_m, tol_m=tol_m, retry=False)
            if again.converged:
                return again
    return sol


def _exact_with_limits(leg: LegModel, p_d: Array, q: Array, force: Array,
                       tol_m: float) -> tuple[Array, BoolArray, int]:
    """Phase 2: Eqs. (25)-(26) exactly with the joints of an active set held at their limits.
    The candidates are the joints the simulation left at (or within 0.05 rad of) a limit; each
    subset of them (smallest first) is tried from the simulation's state, and the solution kept
    is the one of least strain energy that reaches the target inside the limits, preferring
    those whose held joints the equilibrium pushes against their limits (the KKT sign)."""
    lo, hi = leg.lower, leg.upper
    near = np.nonzero((q <= lo + 0.05) | (q >= hi - 0.05))[0]
    best: tuple[int, float, Array, BoolArray] | None = None
    total = 0
    for size in range(len(near) + 1):
        for subset in itertools.combinations(near.tolist(), size):
            held = np.zeros(leg.n, dtype=bool)
            held[list(subset)] = True
            q_try = q.copy()
            q_try[held] = np.where(q[held] - lo[held] < hi[held] - q[held], lo[held], hi[held])
            q_new, f_new, n = newton_equilibrium(leg, p_d, q_try, force, ~held, tol_m)
            total += n
            if not np.all(np.isfinite(q_new)) or not leg.within(q_new, 1e-9):
                continue
            if float(np.linalg.norm(leg.fk(q_new) - p_d)) > tol_m:
                continue
            gen = leg.jacobian(q_new).T @ f_new - leg.k * (q_new - leg.q_mr)
            at_hi = q_new >= hi - 1e-12
            kkt_ok = bool(np.all(np.where(at_hi, gen >= -1e-9, gen <= 1e-9)[held]))
            key = (0 if kkt_ok else 1, leg.strain_energy(q_new))
            if best is None or key < (best[0], best[1]):
                best = (key[0], key[1], np.clip(q_new, lo, hi), held)
        if best is not None and best[0] == 0:
            break
    if best is None:
        return q, (q >= hi) | (q <= lo), total
    return best[2], best[3], total



# ---- the exact MMP method (Eqs. 46-51) ----------------------------------------------------------
def mmp(leg: LegModel, target: npt.ArrayLike, *, step_m: float = 2e-3, correct: bool = True,
        tol_m: float = 1e-7) -> IKSolution:
    """The MMP method from the unloaded position q_mr along the straight foot path to `target`
    (steps of at most `step_m`), ignoring joint limits (see the module doc)."""
    p_d = np.asarray(target, dtype=np.float64)
    q = leg.q_mr.copy()
    if not leg.redundant:
        return _rear(leg, p_d, q, tol_m, "mmp")
    free = np.ones(leg.n, dtype=bool)
    p0 = leg.fk(q)
    n_steps = max(1, math.ceil(float(np.linalg.norm(p_d - p0)) / step_m))
    path = p0 + np.outer(np.linspace(0.0, 1.0, n_steps + 1), p_d - p0)
    force = np.zeros(3)
    iters = 0
    try:
        for k in range(1, n_steps + 1):
            jac = leg.jacobian(q)
            force = foot_force(jac, leg.k, q - leg.q_mr)  # Eq. (51)
            jstar, _ = mmp_pinv(jac, leg.k, gamma(leg.hessian(q), force))  # Eqs. (46), (47)
            q = q + jstar @ (path[k] - path[k - 1])  # Eq. (49)
            if correct:
                force = foot_force(leg.jacobian(q), leg.k, q - leg.q_mr)
                q, force, n = newton_equilibrium(leg, path[k], q, force, free, tol_m, iters=8)
                iters += n
        force = foot_force(leg.jacobian(q), leg.k, q - leg.q_mr)
        q, force, n = newton_equilibrium(leg, p_d, q, force, free, tol_m)
        iters += n
    except np.linalg.LinAlgError:
        pass
    if not np.all(np.isfinite(q)):
        q = leg.q_mr.copy()
    return _solution(leg, q, p_d, tol_m * 10, "mmp", np.zeros(leg.n, dtype=bool), iters + n_steps)


def solve_quasi_static(leg: LegModel, target_foot_xyz: npt.ArrayLike,
                       q0: npt.ArrayLike | None = None, **kwargs: Any) -> Array:
    """q from `quasi_static` (raises `IKError` if the foot did not reach the target)."""
    sol = quasi_static(leg, target_foot_xyz, q0, **kwargs)
    if not sol.converged:
        raise IKError(f"{leg.name}: quasi-static missed the target by {sol.error_m:.3g} m")
    return sol.q


def solve_mmp(leg: LegModel, target_foot_xyz: npt.ArrayLike, **kwargs: Any) -> Array:
    """q from `mmp` (raises `IKError` if the foot did not reach the target; the result may lie
    outside the joint limits, as the seed's MMP method ignores them)."""
    sol = mmp(leg, target_foot_xyz, **kwargs)
    if not sol.converged:
        raise IKError(f"{leg.name}: MMP missed the target by {sol.error_m:.3g} m")
    return sol.q
