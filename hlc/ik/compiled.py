"""The run-time IK's Newton solve, compiled (numba): the same arithmetic as the numpy reference.

`LegTracker` (`hlc.ik.tracker`) asks for one leg's equilibrium every period, six legs 80 times a
second. In numpy each solve is some hundred calls on arrays of three to eight elements, where
the call, not the arithmetic, is the cost (0.4-0.6 ms for a front or middle leg). Here the whole
solve — the leg's chain (`kinematics.legs`: foot centre and Jacobian), the Hessian by central
differences of the Jacobian, Gamma (Eq. 47), the Newton system of Eqs. (25)-(26) and its
least-squares step — is one compiled call, with the operations in the order of the reference:

- `chain` (`kinematics.chain_kernel`) is `kinematics.legs._Leg.chain` on floats, to the bit;
- `hessian` is `strain_energy.LegModel.hessian` (h = 1e-5, symmetrised);
- `newton_equilibrium` and `newton_position` are `strain_energy.newton_equilibrium_reference`
  and `_newton_position`, with numpy's `lstsq` cutoff (rcond = eps max(M, N)).

`tests/test_ik_compiled.py` holds them to the reference: the chain to 1e-12 m, the solutions to
1e-9 rad over random targets. The machine code is cached next to this file (numba's
`cache=True`), so only the first process after an install compiles (a few seconds).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache
from kinematics.chain_kernel import chain

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]
HESSIAN_STEP = 1e-5  # rad, as LegModel.hessian
EPS = float(np.finfo(np.float64).eps)


@njit(cache=True)
def hessian(q, slots, geom):  # type: ignore[no-untyped-def]
    """(3, n, n) d^2 p_k / dq_i dq_l, central differences of the Jacobian, symmetrised."""
    n = len(q)
    out = np.empty((3, n, n))
    foot = np.empty(3)
    jp, jm = np.empty((3, n)), np.empty((3, n))
    for ell in range(n):
        qp, qm = q.copy(), q.copy()
        qp[ell] += HESSIAN_STEP
        qm[ell] -= HESSIAN_STEP
        chain(qp, slots, geom, foot, jp)
        chain(qm, slots, geom, foot, jm)
        for k in range(3):
            for i in range(n):
                out[k, i, ell] = (jp[k, i] - jm[k, i]) / (2.0 * HESSIAN_STEP)
    sym = np.empty((3, n, n))
    for k in range(3):
        for i in range(n):
            for ell in range(n):
                sym[k, i, ell] = (out[k, i, ell] + out[k, ell, i]) / 2.0
    return sym


@njit(cache=True)
def _norm(v):  # type: ignore[no-untyped-def]
    return math.sqrt(np.sum(v * v))


@njit(cache=True)
def _square_solve(a, rhs):  # type: ignore[no-untyped-def]
    """The Newton step: LU (a quarter of the least-squares solve's cost) where the system is
    regular and the LU solution satisfies it to rounding — there it has one solution, which the
    reference's least squares finds too — else numpy's least squares, as the reference."""
    try:
        x = np.linalg.solve(a, rhs)
    except Exception:  # exactly singular
        return np.linalg.lstsq(a, rhs, EPS * a.shape[0])[0]
    if np.all(np.isfinite(x)) and _norm(a @ x - rhs) <= 1e-12 * (1.0 + _norm(rhs)):
        return x
    return np.linalg.lstsq(a, rhs, EPS * a.shape[0])[0]


@njit(cache=True)
def newton_position(q0, slots, geom, target, free, iters):  # type: ignore[no-untyped-def]
    """Least-squares Newton on p(q) = target over the free joints."""
    q = q0.copy()
    n = len(q)
    idx = np.nonzero(free)[0]
    foot, jac = np.empty(3), np.empty((3, n))
    if len(idx) == 0:  # nothing to move (numpy's lstsq gives an empty step)
        return q
    for _ in range(iters):
        chain(q, slots, geom, foot, jac)
        e = target - foot
        if _norm(e) < 1e-13:
            break
        if not np.all(np.isfinite(jac)) or not np.all(np.isfinite(e)):
            q[:] = np.nan  # diverged: the caller sees a non-finite posture (numpy would raise)
            return q
        jf = np.ascontiguousarray(jac[:, idx])
        step = np.linalg.lstsq(jf, e, EPS * max(jf.shape[0], jf.shape[1]))[0]
        for m in range(len(idx)):
            q[idx[m]] += step[m]
    return q


@njit(cache=True)
def newton_equilibrium(q0, force0, slots, geom, k, q_mr, target, free, tol, iters, max_step):  # type: ignore[no-untyped-def]
    """(q, F, iterations) of K_f dq_f = J_f^T F, p(q) = target over the free joints."""
    q, force = q0.copy(), force0.copy()
    idx = np.nonzero(free)[0]
    nf = len(idx)
    if nf <= 3:
        return newton_position(q, slots, geom, target, free, 30), force, 0
    n = len(q)
    kf = k[idx]
    foot, jac = np.empty(3), np.empty((3, n))
    it = 0
    for it in range(1, iters + 1):
        chain(q, slots, geom, foot, jac)
        jf = np.ascontiguousarray(jac[:, idx])
        dq = (q - q_mr)[idx]
        r1 = kf * dq - jf.T @ force
        r2 = foot - target
        if _norm(r2) < tol * 1e-3 and _norm(r1) < 1e-12 * (1.0 + np.max(kf)):
            break
        hess = hessian(q, slots, geom)
        a = np.zeros((nf + 3, nf + 3))
        for i in range(nf):
            for ell in range(nf):
                gam = (hess[0, idx[i], idx[ell]] * force[0] + hess[1, idx[i], idx[ell]] * force[1]
                       + hess[2, idx[i], idx[ell]] * force[2])
                a[i, ell] = (kf[i] if i == ell else 0.0) - gam
            for r in range(3):
                a[i, nf + r] = -jf[r, i]
                a[nf + r, i] = jf[r, i]
        rhs = np.empty(nf + 3)
        rhs[:nf] = -r1
        rhs[nf:] = -r2
        if not np.all(np.isfinite(a)) or not np.all(np.isfinite(rhs)):
            q[:] = np.nan  # diverged: the caller sees a non-finite posture (numpy would raise)
            return q, force, it
        step = _square_solve(a, rhs)
        big = 1e-300
        for i in range(nf):
            big = max(big, abs(step[i]))
        scale = min(1.0, max_step / big)
        for i in range(nf):
            q[idx[i]] += scale * step[i]
        for r in range(3):
            force[r] = force[r] + scale * step[nf + r]
    return q, force, it


@njit(cache=True)
def _foot_force(jac, k, dq):  # type: ignore[no-untyped-def]
    """Eq. (51), as `equilibrium.foot_force`."""
    return np.linalg.solve(jac @ jac.T, jac @ (k * dq))


@njit(cache=True)
def track(q0, force0, held0, slots, geom, k, q_mr, lo, hi, target, tol, iters, reach_tol):  # type: ignore[no-untyped-def]
    """`LegTracker.solve` after its input check: release, the Eq. (40) loop, the clip, the
    reach test and the nearest posture inside the limits. Returns (q, F, held, error, reached)."""
    n = len(q0)
    foot, jac = np.empty(3), np.empty((3, n))
    held = held0.copy()
    if held.any():  # release the joints the equilibrium no longer pushes against their limit
        chain(q0, slots, geom, foot, jac)
        gen = jac.T @ force0 - k * (q0 - q_mr)
        for i in range(n):
            inward = gen[i] < 0.0 if q0[i] >= hi[i] - 1e-9 else gen[i] > 0.0
            if inward:
                held[i] = False
    q, force = q0.copy(), force0.copy()
    for _ in range(n):
        q_try, f_try, _ = newton_equilibrium(q, force, slots, geom, k, q_mr, target, ~held, tol, iters, 0.2)
        if not np.all(np.isfinite(q_try)):
            break
        out = np.zeros(n, dtype=np.bool_)
        for i in range(n):
            out[i] = (not held[i]) and (q_try[i] < lo[i] or q_try[i] > hi[i])
        if not out.any():
            q, force = q_try, f_try
            break
        held |= out
        q = q_try.copy()
        for i in range(n):
            if held[i]:
                q[i] = min(max(q[i], lo[i]), hi[i])
    for i in range(n):
        q[i] = min(max(q[i], lo[i]), hi[i])
    chain(q, slots, geom, foot, jac)
    error = _norm(foot - target)
    reached = error <= reach_tol
    if not reached:
        for _ in range(20):  # position-only damped least squares inside the limits
            chain(q, slots, geom, foot, jac)
            e = target - foot
            if _norm(e) < 1e-7:
                break
            step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), e)
            for i in range(n):
                q[i] = min(max(q[i] + step[i], lo[i]), hi[i])
        chain(q, slots, geom, foot, jac)
        error = _norm(foot - target)
        reached = error <= reach_tol
        force = _foot_force(jac, k, q - q_mr)
    return q, force, held, error, reached


@njit(cache=True)
def quasi_static_run(q0, target, slots, geom, k, c, q_mr, lo, hi, kt, dt, t_max, sim_tol):  # type: ignore[no-untyped-def]
    """Phase 1 of `strain_energy.quasi_static` (Eqs. 37-40): the linearised implicit Euler of
    Eq. (38) under the pull F = t K_t e of Eq. (39), joints at a limit that would move outward
    stopped (Eq. 40), until the foot is within `sim_tol`, it stalls (every 500 steps the error
    must shrink by a tenth) or t reaches `t_max`. Returns (q, F, steps)."""
    n = len(q0)
    q = q0.copy()
    foot, jac = np.empty(3), np.empty((3, n))
    force = np.zeros(3)
    t, steps, last_err = 0.0, 0, math.inf
    while t < t_max:
        steps += 1
        t += dt
        chain(q, slots, geom, foot, jac)
        e = target - foot
        force = t * kt * e
        err = _norm(e)
        if err < sim_tol and steps > 1:
            break
        if steps % 500 == 0:  # stalled (a limit, or a stretched leg): phase 2 takes over
            if err > 0.9 * last_err:
                break
            last_err = err
        # (C/dt + t K_t J^T J + K) dq = J^T F - K (q - q_mr)
        rhs = jac.T @ force - k * (q - q_mr)
        lhs = t * kt * (jac.T @ jac)
        for i in range(n):
            lhs[i, i] += c[i] / dt + k[i]
        moving = np.ones(n, dtype=np.bool_)
        dq = np.zeros(n)
        for _ in range(n):
            idx = np.nonzero(moving)[0]
            m = len(idx)
            sub = np.empty((m, m))
            sub_rhs = np.empty(m)
            for i in range(m):
                sub_rhs[i] = rhs[idx[i]]
                for j in range(m):
                    sub[i, j] = lhs[idx[i], idx[j]]
            dq[:] = 0.0
            if m:
                sol = np.linalg.solve(sub, sub_rhs)
                for i in range(m):
                    dq[idx[i]] = sol[i]
            stopped = False
            for i in range(n):
                if moving[i] and ((q[i] >= hi[i] and dq[i] > 0.0) or (q[i] <= lo[i] and dq[i] < 0.0)):
                    moving[i] = False
                    stopped = True
            if not stopped:
                break
        for i in range(n):
            q[i] = min(max(q[i] + dq[i], lo[i]), hi[i])
    return q, force, steps


@njit(cache=True)
def track_legs(q, force, held, joints, slots, geom, k, q_mr, lo, hi, targets, tol, iters, reach_tol,  # type: ignore[no-untyped-def]
               error, reached):
    """`track` for every leg in one call, in place: leg i's state is row i of `q`, `force`,
    `held` (its first `joints[i]` entries; the padded arrays `slots`, `k`, `q_mr`, `lo`, `hi`
    likewise), its target row i of `targets`; its error and reached flag go to `error[i]`,
    `reached[i]`. `BodyIK.solve` calls it where six calls cost a Python wrapper each."""
    for i in range(q.shape[0]):
        n = joints[i]
        q_i, f_i, h_i, e_i, r_i = track(
            q[i, :n].copy(), force[i].copy(), held[i, :n].copy(), slots[i, :n].copy(), geom[i],
            k[i, :n].copy(), q_mr[i, :n].copy(), lo[i, :n].copy(), hi[i, :n].copy(), targets[i].copy(),
            tol, iters, reach_tol)
        q[i, :n] = q_i
        force[i] = f_i
        held[i, :n] = h_i
        error[i] = e_i
        reached[i] = r_i
