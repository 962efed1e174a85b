"""The force distribution of `hlc.posture.distribution`, compiled (numba). That module's
docstring is the method; its functions are thin wrappers over these.

Why compiled: the distribution is a handful of 3- to 9-element linear systems a period (the
load QP's KKT solves, six 2 x 2 push targets, the push directions' least squares), and numpy's
call overhead on such arrays was most of the posture step (about 350 of its 600 us). The
solves are LAPACK's (numba's np.linalg, as numpy's): the answers agree with the numpy code they
replace to rounding (its tests hold them to the KKT conditions, an exhaustive enumeration of
active sets and the force and moment rows); they are not bit-identical to it, and need not be:
FOOT_FORCES leave the HLC as half-precision floats.

No I/O; arrays in, new arrays out.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

Array = npt.NDArray[np.float64]

PHASE1_REGULARISATION = 1e-12
COP_TOL_M = 1e-9  # a COP this close to the reachable set counts as reachable
EPS = float(np.finfo(np.float64).eps)
MAX_ITER = 100
TOL = 1e-12


@njit(cache=True)
def center_of_pressure(fx: float, fy: float, fz: float, mx: float, my: float,
                       z: float) -> tuple[float, float]:
    """Eq. (16): (x_cop, y_cop) of the virtual leg producing force (fx, fy, fz), moment
    (mx, my, .) about the body origin, the stance feet at mean height z (F_z > 0)."""
    return (z * fx - my) / fz, (z * fy + mx) / fz


@njit(cache=True)
def active_set_qp(h, g, a, b, lo, hi, x0, max_iter, tol):  # type: ignore[no-untyped-def]
    """(x, iterations, converged): `distribution.active_set_qp`'s primal active-set method for
    min 1/2 x^T h x + g^T x s.t. a x = b, lo <= x <= hi, with its anti-cycling memory (each
    working set remembers, while x stays put, the bound it released)."""
    n, m = x0.shape[0], b.shape[0]
    x = np.empty(n)
    state = np.zeros(n, dtype=np.int64)  # 0 free, -1 clamped at lo, +1 clamped at hi
    for i in range(n):
        x[i] = min(max(x0[i], lo[i]), hi[i])
        if x[i] <= lo[i]:
            state[i] = -1
        elif x[i] >= hi[i]:
            state[i] = 1
    stalled = np.zeros(n, dtype=np.bool_)
    released_at = np.full(3 ** n, -1, dtype=np.int64)  # working set (base 3) -> bound released
    gmax = 0.0
    for i in range(n):
        gmax = max(gmax, abs(g[i]))
    for it in range(1, max_iter + 1):
        free = np.nonzero(state == 0)[0]
        fixed = np.nonzero(state != 0)[0]
        k = free.shape[0]
        kkt = np.zeros((k + m, k + m))
        rhs = np.empty(k + m)
        for r in range(k):
            fr = free[r]
            for c in range(k):
                kkt[r, c] = h[fr, free[c]]
            for c in range(m):
                kkt[r, k + c] = a[c, fr]
                kkt[k + c, r] = a[c, fr]
            acc = 0.0
            for j in fixed:
                acc += h[fr, j] * x[j]
            rhs[r] = -(g[fr] + acc)
        for c in range(m):
            acc = 0.0
            for j in fixed:
                acc += a[c, j] * x[j]
            rhs[k + c] = b[c] - acc
        sol = np.linalg.lstsq(kkt, rhs, 1e-13)[0]
        # ratio test: the first bound the step to the subproblem's minimiser crosses
        alpha, block, side = 1.0, -1, 0
        pmax = 0.0
        for r in range(k):
            i = free[r]
            p = sol[r] - x[i]
            pmax = max(pmax, abs(p))
            if sol[r] < lo[i]:
                step = (lo[i] - x[i]) / p if p < 0 else 0.0
                if step < alpha:
                    alpha, block, side = step, i, -1
            elif sol[r] > hi[i]:
                step = (hi[i] - x[i]) / p if p > 0 else 0.0
                if step < alpha:
                    alpha, block, side = step, i, 1
        if block >= 0:  # clamp the blocking leg, re-solve
            if alpha * pmax > tol:  # x moves: any bound may be worth releasing again
                stalled[:] = False
                released_at[:] = -1
            a_step = max(alpha, 0.0)
            for r in range(k):
                i = free[r]
                x[i] = x[i] + a_step * (sol[r] - x[i])
            x[block] = lo[block] if side < 0 else hi[block]
            state[block] = side
            continue
        if k and pmax > tol:
            stalled[:] = False
            released_at[:] = -1
        for r in range(k):
            x[free[r]] = sol[r]
        if fixed.shape[0] == 0:
            return x, it, True
        # multipliers of the clamped bounds: h x + g = a^T mu + nu, nu >= 0 at lo, <= 0 at hi
        working = 0
        scale = 1
        for i in range(n):
            working += (state[i] + 1) * scale
            scale *= 3
        if released_at[working] >= 0:  # back here with no step: that release leads nowhere
            stalled[released_at[working]] = True
        best, j_best = -math.inf, 0
        for i in range(n):
            nu = g[i]
            for c in range(n):
                nu += h[i, c] * x[c]
            for c in range(m):
                nu -= a[c, i] * -sol[k + c]
            wrong = -nu if state[i] < 0 else (nu if state[i] > 0 else 0.0)
            if stalled[i]:
                wrong = 0.0
            if wrong > best:
                best, j_best = wrong, i
        if best <= tol * (1.0 + gmax):
            return x, it, True
        state[j_best] = 0  # release the most wrong-signed bound
        released_at[working] = j_best
    return x, max_iter, False


@njit(cache=True)
def distribute_load(xy, cop_x, cop_y, n_star, upper):  # type: ignore[no-untyped-def]
    """(n, achieved COP x, y, feasible, iterations, converged): Eq. (17) under sum n = 1, the
    COP rows and 0 <= n <= upper; the equality-only answer when it is within the bounds, else
    phase 1 (a feasible start, or the nearest reachable COP) and the active-set solve."""
    d = n_star.shape[0]
    a = np.empty((3, d))
    for i in range(d):
        a[0, i] = 1.0
        a[1, i] = xy[i, 0]
        a[2, i] = xy[i, 1]
    b = np.array((1.0, cop_x, cop_y))
    lo = np.zeros(d)
    # (small products as loops: each matrix product would compile a BLAS call of its own)
    normal, resid = np.empty((3, 3)), np.empty(3)
    for r in range(3):
        acc = 0.0
        for i in range(d):
            acc += a[r, i] * n_star[i]
        resid[r] = b[r] - acc
        for c in range(3):
            acc = 0.0
            for i in range(d):
                acc += a[r, i] * a[c, i]
            normal[r, c] = acc
    ok = True
    try:
        lam = np.linalg.solve(normal, resid)
    except Exception:  # numba raises a plain exception for a singular system
        ok = False
    if ok:
        n = n_star.copy()
        for i in range(d):
            n[i] += a[0, i] * lam[0] + a[1, i] * lam[1] + a[2, i] * lam[2]
        inside = True
        worst = 0.0
        for i in range(d):
            if not (n[i] >= 0.0 and n[i] <= upper[i]):
                inside = False
        for r in range(3):
            acc = 0.0
            for i in range(d):
                acc += a[r, i] * n[i]
            worst = max(worst, abs(acc - b[r]))
        if inside and worst <= 1e-12:
            return n, cop_x, cop_y, True, 1, True
    eps = PHASE1_REGULARISATION
    h1 = np.empty((d, d))
    for i in range(d):
        for j in range(d):
            h1[i, j] = xy[i, 0] * xy[j, 0] + xy[i, 1] * xy[j, 1] + (eps if i == j else 0.0)
    g1 = -(xy[:, 0] * cop_x + xy[:, 1] * cop_y) - eps * n_star
    start = upper / upper.sum()
    x1, it1, conv1 = active_set_qp(h1, g1, a[:1].copy(), b[:1].copy(), lo, upper, start, MAX_ITER, TOL)
    rx, ry = 0.0, 0.0
    for i in range(d):
        rx += xy[i, 0] * x1[i]
        ry += xy[i, 1] * x1[i]
    feasible = math.hypot(rx - cop_x, ry - cop_y) <= COP_TOL_M
    if not feasible:
        b[1], b[2] = rx, ry
    x, it2, conv2 = active_set_qp(np.eye(d), -n_star, a, b, lo, upper, x1, MAX_ITER, TOL)
    feasible = feasible and conv2
    if feasible:
        return x, cop_x, cop_y, True, it1 + it2, conv1 and conv2
    ax, ay = 0.0, 0.0
    for i in range(d):
        ax += xy[i, 0] * x[i]
        ay += xy[i, 1] * x[i]
    return x, ax, ay, False, it1 + it2, conv1 and conv2


@njit(cache=True)
def push_targets(jac, joints, max_ratio):  # type: ignore[no-untyped-def]
    """(d, 2) c*: per leg the (c_x, c_y) minimising |J^T (c_x, c_y, 1)|^2, J its heading-frame
    Jacobian (`jac[i, :, :joints[i]]`), capped at |c*| <= max_ratio."""
    d = jac.shape[0]
    out = np.zeros((d, 2))
    for i in range(d):
        s11 = s12 = s22 = r1 = r2 = 0.0
        for c in range(joints[i]):
            a1, a2, a3 = jac[i, 0, c], jac[i, 1, c], jac[i, 2, c]
            s11 += a1 * a1
            s12 += a1 * a2
            s22 += a2 * a2
            r1 -= a1 * a3
            r2 -= a2 * a3
        ridge = 1e-9 * (s11 + s22) + 1e-15
        s11 += ridge
        s22 += ridge
        det = s11 * s22 - s12 * s12
        cx, cy = (s22 * r1 - s12 * r2) / det, (s11 * r2 - s12 * r1) / det
        norm = math.hypot(cx, cy)
        if norm > max_ratio:
            cx, cy = cx * max_ratio / norm, cy * max_ratio / norm
        out[i, 0], out[i, 1] = cx, cy
    return out


@njit(cache=True)
def push_directions(n, xy, c_star, fx_fz, fy_fz, mz_fz):  # type: ignore[no-untyped-def]
    """(d, 2) c: the least change from c* meeting rows 1, 2 and 5 of Eq. (8) (rows 1 and 2
    only with one loaded foot), the minimum-norm least-squares solution on those rows."""
    d = n.shape[0]
    loaded = 0
    for i in range(d):
        if n[i] > 1e-9:
            loaded += 1
    rows = 2 if loaded < 2 else 3
    g = np.zeros((rows, 2 * d))
    for i in range(d):
        g[0, 2 * i] = n[i]
        g[1, 2 * i + 1] = n[i]
        if rows == 3:
            g[2, 2 * i] = -n[i] * xy[i, 1]
            g[2, 2 * i + 1] = n[i] * xy[i, 0]
    cs = c_star.copy().reshape(2 * d)
    want = np.array((fx_fz, fy_fz, mz_fz))
    r = np.empty(rows)
    for k in range(rows):
        acc = 0.0
        for i in range(2 * d):
            acc += g[k, i] * cs[i]
        r[k] = want[k] - acc
    delta = np.linalg.lstsq(g, r, EPS * max(rows, 2 * d))[0]
    return (cs + delta).reshape(d, 2)


@njit(cache=True)
def distribute(feet, weights, force, moment, jac, joints, min_fz, max_fz, max_ratio):  # type: ignore[no-untyped-def]
    """`distribution.distribute`: (forces, n, c, c*, desired COP, realised COP, F_z, feasible,
    iterations), every array over all legs (zeros out of stance)."""
    legs = weights.shape[0]
    part = np.nonzero(weights > 0.0)[0]
    fz = min(max(force[2], min_fz), max_fz)
    forces = np.zeros((legs, 3))
    n_all, c_all, cs_all = np.zeros(legs), np.zeros((legs, 2)), np.zeros((legs, 2))
    if part.shape[0] == 0:
        return forces, n_all, c_all, cs_all, (0.0, 0.0), (0.0, 0.0), fz, False, 0
    w = weights[part]
    sw = w.sum()
    z = 0.0
    for r in range(part.shape[0]):
        z += w[r] * feet[part[r], 2]
    z /= sw
    cop_x, cop_y = center_of_pressure(force[0], force[1], fz, moment[0], moment[1], z)
    upper = w / sw if sw < 1.0 else w.copy()
    xy = np.empty((part.shape[0], 2))
    for r in range(part.shape[0]):
        xy[r, 0], xy[r, 1] = feet[part[r], 0], feet[part[r], 1]
    n, ax, ay, feasible, iterations, _ = distribute_load(xy, cop_x, cop_y, w / sw, upper)
    c_star = push_targets(jac[part], joints[part], max_ratio)
    c = push_directions(n, xy, c_star, force[0] / fz, force[1] / fz, moment[2] / fz)
    for r in range(part.shape[0]):
        leg = part[r]
        n_all[leg] = n[r]
        c_all[leg, 0], c_all[leg, 1] = c[r, 0], c[r, 1]
        cs_all[leg, 0], cs_all[leg, 1] = c_star[r, 0], c_star[r, 1]
        forces[leg, 0] = n[r] * fz * c[r, 0]
        forces[leg, 1] = n[r] * fz * c[r, 1]
        forces[leg, 2] = n[r] * fz
    return forces, n_all, c_all, cs_all, (cop_x, cop_y), (ax, ay), fz, feasible, iterations
