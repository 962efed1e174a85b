"""Force distribution (seed section 3.4): virtual F, M on the body -> one force per stance foot.

All vectors here are in the heading frame (`hlc.posture.estimate`: body origin, z up along
gravity, x along the body's heading; the seed's footnote 7 lets Eq. (1) be premultiplied by
C_N1), feet p_l = (x_l, y_l, z_l) relative to the body origin. Per foot

    F_l = n_l F_z (c_xl, c_yl, 1)                                            (Eqs. 6, 7)

1. Centre of pressure, Eq. (16), with z the stance feet's mean height (footnote 8):
       x_cop = (z F_x - M_y) / F_z,   y_cop = (z F_y + M_x) / F_z.
2. Load responsibilities n (Eq. 17): minimise E_n = 1/2 sum (n_l - n*_l)^2 subject to
       sum n_l = 1,  sum n_l x_l = x_cop,  sum n_l y_l = y_cop   (Eqs. 6, 15)
       0 <= n_l <= u_l,
   a strictly convex QP solved EXACTLY by a primal ACTIVE-SET method (`active_set_qp`): each
   iteration solves the equality-constrained subproblem on the free legs through its KKT
   system (legs in the working set clamped at their bound), steps towards it until a bound
   blocks (that leg is clamped and the problem re-solved), and when the subproblem's solution
   is feasible checks the bound multipliers, releasing the leg with the most wrong-signed one,
   until the point is feasible AND optimal (KKT conditions hold). The common case (nothing at
   a bound) is the first solve: n = n* + A^T (A A^T)^-1 (b - A n*), one 3 x 3 system. A
   starting point for the general case comes from phase 1, the same solver on
   min 1/2 |sum n_l p_l - cop|^2 (+ 1e-12 |n - n*|^2) s.t. sum n = 1, 0 <= n <= u, from
   n = u / sum u: it finds a feasible n when the COP is reachable, and otherwise the nearest
   reachable COP, which is then used instead (`feasible` False, `cop` the achieved one; the
   COP rows, i.e. M_x and M_y, are then not met, F and M_z still are).
   The upper bound u_l = 1 for a leg fully in stance (sum n = 1 and n >= 0 already imply it).
3. Push directions c (Eq. 18): minimise E_c = 1/2 sum |c_l - c*_l|^2 subject to the first,
   second and fifth rows of Eq. (8) (the seed keeps these as constraints):
       sum n_l c_xl = F_x/F_z,  sum n_l c_yl = F_y/F_z,  sum n_l (x_l c_yl - y_l c_xl) = M_z/F_z,
   closed form c = c* + G^T (G G^T)^-1 (h - G c*), one 3 x 3 system. So F_x, F_y, F_z and M_z
   are reproduced exactly whatever n is (M_z needs two loaded feet: with the COP projected
   onto a single foot only the force rows are kept); M_x, M_y exactly when the COP is
   reachable and the stance feet are level (z_l = z), else to the footnote-8 approximation.
   c*_l, "determined by minimizing joint torques in the leg" (section 3.4 after Eq. 19): with
   the leg's Jacobian J_l (body frame) and tau_l = -J_l^T C_h^T F_l (the LLC's law,
   `llc.control.background`), (c*_x, c*_y) minimises |tau_l|^2 = f_z^2 |J_l^T C_h^T (c_x,
   c_y, 1)|^2: a 2 x 2 least-squares solve per leg (`push_targets`), capped at
   |c*| <= max_push_ratio.

Merging into and out of stance (seed section 4.2): each leg has a stance weight w_l in 0..1
that ramps over `ramp_s` (`hlc.posture.foot_forces`). The ramp enters the optimisation in two
places, both continuous in w: the leg's desired responsibility n*_l = w_l / sum w (so a leg
that is merging asks for little load), and its upper bound u_l = w_l (so an unloading leg's
n_l is driven to 0 by the time w_l reaches 0, and a loading leg can take at most w_l). A leg
with w_l = 0 is out of the problem (n_l = 0, zero force). Since E_n is strictly convex and
the constraints move continuously with w, n (and so every F_l) moves continuously too: no
jump when a leg's weight ramps. (If sum w < 1, u = w / sum w so that sum n = 1 stays
feasible.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

PHASE1_REGULARISATION = 1e-12
COP_TOL_M = 1e-9  # a COP this close to the reachable set counts as reachable


@dataclass(frozen=True, slots=True)
class QpResult:
    x: Array
    iterations: int
    converged: bool


def active_set_qp(h: Array, g: Array, a: Array, b: Array, lo: Array, hi: Array, x0: Array,
                  max_iter: int = 100, tol: float = 1e-12) -> QpResult:
    """Primal active-set method for min 1/2 x^T h x + g^T x s.t. a x = b, lo <= x <= hi (h
    positive semidefinite, positive definite on the feasible directions for a unique answer),
    from `x0` within the bounds (the equality may be off: full steps restore it). Each
    iteration solves the subproblem's KKT system by least squares (exact where it is regular,
    the minimum-norm solution where free legs are too few or collinear).

    Degenerate points (anti-cycling): where the free legs' equality rows are dependent (an
    unreachable COP projected onto an edge of the support polygon: two legs, three rows) the
    multipliers are not unique, and the least-squares ones may call for releasing a bound that
    the next solve clamps again at once, with no step (released, blocked, released, or a longer
    loop through other bounds), until `max_iter`: 23 of 398 solves of a 10 s walk did, 2,300
    of their 3,041 iterations. So while x stays put (no step longer than `tol`) each working
    set remembers the bound it released; back at that working set, that bound stays clamped and
    the next most wrong-signed one is tried; with none left, no release gives a feasible
    descent and the point is optimal."""
    n, m = len(x0), len(b)
    x = np.clip(np.asarray(x0, dtype=np.float64), lo, hi)
    state = np.zeros(n, dtype=np.int8)  # 0 free, -1 clamped at lo, +1 clamped at hi
    state[x <= lo] = -1
    state[(x >= hi) & (state == 0)] = 1
    stalled = np.zeros(n, dtype=bool)  # bounds released at this x that led back here
    released_at: dict[bytes, int] = {}  # working set -> the bound released from it, at this x
    for it in range(1, max_iter + 1):
        free = state == 0
        fixed = ~free
        k = int(free.sum())
        kkt = np.zeros((k + m, k + m))
        kkt[:k, :k] = h[np.ix_(free, free)]
        af = a[:, free]
        kkt[:k, k:] = af.T
        kkt[k:, :k] = af
        rhs = np.empty(k + m)
        rhs[:k] = -(g[free] + h[np.ix_(free, fixed)] @ x[fixed])
        rhs[k:] = b - a[:, fixed] @ x[fixed]
        sol = np.linalg.lstsq(kkt, rhs, rcond=1e-13)[0]
        target = sol[:k]
        mu = -sol[k:]
        xf = x[free]
        p = target - xf
        # ratio test: the first bound the step to the subproblem's minimiser crosses
        alpha, block, side = 1.0, -1, 0
        idx = np.flatnonzero(free)
        for j in range(k):
            if target[j] < lo[idx[j]]:
                step = (lo[idx[j]] - xf[j]) / p[j] if p[j] < 0 else 0.0
                if step < alpha:
                    alpha, block, side = step, idx[j], -1
            elif target[j] > hi[idx[j]]:
                step = (hi[idx[j]] - xf[j]) / p[j] if p[j] > 0 else 0.0
                if step < alpha:
                    alpha, block, side = step, idx[j], 1
        if block >= 0:  # clamp the blocking leg, re-solve
            if alpha * float(np.abs(p).max()) > tol:  # x moves: any bound may be worth releasing
                stalled[:] = False
                released_at.clear()
            x[free] = xf + max(alpha, 0.0) * p
            x[block] = lo[block] if side < 0 else hi[block]
            state[block] = side
            continue
        if k and float(np.abs(p).max()) > tol:
            stalled[:] = False
            released_at.clear()
        x[free] = target
        if not fixed.any():
            return QpResult(x, it, True)
        # multipliers of the clamped bounds: h x + g = a^T mu + nu, nu >= 0 at lo, <= 0 at hi
        nu = h @ x + g - a.T @ mu
        wrong = np.where(state < 0, -nu, np.where(state > 0, nu, 0.0))
        working = state.tobytes()
        if working in released_at:  # back here with no step: that release leads nowhere
            stalled[released_at[working]] = True
        wrong[stalled] = 0.0
        j = int(np.argmax(wrong))
        if wrong[j] <= tol * (1.0 + float(np.abs(g).max())):
            return QpResult(x, it, True)
        state[j] = 0  # release the most wrong-signed bound
        released_at[working] = j
    return QpResult(x, max_iter, False)


def center_of_pressure(force: Array, moment: Array, z: float) -> tuple[float, float]:
    """Eq. (16): (x_cop, y_cop) of the virtual leg producing `force`, `moment` (F_z > 0)."""
    fx, fy, fz = force
    return (z * fx - moment[1]) / fz, (z * fy + moment[0]) / fz


@dataclass(frozen=True, slots=True)
class LoadResult:
    n: Array  # (d,) responsibilities of the participating legs
    cop: tuple[float, float]  # the COP they realise (the desired one when feasible)
    feasible: bool
    iterations: int
    converged: bool = True  # both active-set solves met their optimality test


def distribute_load(xy: Array, cop: tuple[float, float], n_star: Array, upper: Array) -> LoadResult:
    """Minimise E_n (Eq. 17) under sum n = 1, the COP rows and 0 <= n <= upper (module doc)."""
    d = len(n_star)
    a = np.empty((3, d))
    a[0] = 1.0
    a[1:] = xy.T
    b = np.array((1.0, cop[0], cop[1]))
    lo = np.zeros(d)
    # fast path: the equality-only solution, if it is within the bounds (the residual check is
    # spelled out: np.allclose costs 19 us here, a twelfth of the whole posture step)
    try:
        lam = np.linalg.solve(a @ a.T, b - a @ n_star)
        n = n_star + a.T @ lam
        if (n >= 0.0).all() and (n <= upper).all() and float(np.abs(a @ n - b).max()) <= 1e-12:
            return LoadResult(n, cop, True, 1)
    except np.linalg.LinAlgError:
        pass
    # phase 1: a feasible start (or the nearest reachable COP)
    eps = PHASE1_REGULARISATION
    h1 = xy @ xy.T + eps * np.eye(d)
    g1 = -(xy @ np.asarray(cop)) - eps * n_star
    start = upper / upper.sum()
    p1 = active_set_qp(h1, g1, a[:1], b[:1], lo, upper, start)
    reached = xy.T @ p1.x
    feasible = math.hypot(reached[0] - cop[0], reached[1] - cop[1]) <= COP_TOL_M
    if not feasible:
        b[1:] = reached
    main = active_set_qp(np.eye(d), -n_star, a, b, lo, upper, p1.x)
    n = main.x
    feasible = feasible and main.converged
    achieved = (float(xy[:, 0] @ n), float(xy[:, 1] @ n))
    return LoadResult(n, cop if feasible else achieved, feasible, p1.iterations + main.iterations,
                      p1.converged and main.converged)


def push_targets(jac_level: list[Array], max_ratio: float) -> Array:
    """(d, 2) c*: per leg the (c_x, c_y) minimising |J^T (c_x, c_y, 1)|^2, J the heading-frame
    foot Jacobian (3 x n_l) = C_h J_body; capped at |c*| <= max_ratio."""
    out = np.zeros((len(jac_level), 2))
    for i, j in enumerate(jac_level):
        a1, a2, a3 = j[0], j[1], j[2]
        s11, s12, s22 = a1 @ a1, a1 @ a2, a2 @ a2
        ridge = 1e-9 * (s11 + s22) + 1e-15
        s11 += ridge
        s22 += ridge
        r1, r2 = -(a1 @ a3), -(a2 @ a3)
        det = s11 * s22 - s12 * s12
        cx, cy = (s22 * r1 - s12 * r2) / det, (s11 * r2 - s12 * r1) / det
        norm = math.hypot(cx, cy)
        if norm > max_ratio:
            cx, cy = cx * max_ratio / norm, cy * max_ratio / norm
        out[i] = cx, cy
    return out


def push_directions(n: Array, xy: Array, c_star: Array, fx_fz: float, fy_fz: float, mz_fz: float) -> Array:
    """(d, 2) c minimising E_c (Eq. 18) under rows 1, 2 and 5 of Eq. (8) (module doc)."""
    d = len(n)
    g = np.zeros((3, 2 * d))
    g[0, 0::2] = n
    g[1, 1::2] = n
    g[2, 0::2] = -n * xy[:, 1]
    g[2, 1::2] = n * xy[:, 0]
    cs = c_star.reshape(-1)
    if int((n > 1e-9).sum()) < 2:  # one loaded foot: M_z is x F_y - y F_x there, not free
        g = g[:2]
        r = np.array((fx_fz, fy_fz)) - g @ cs
    else:
        r = np.array((fx_fz, fy_fz, mz_fz)) - g @ cs
    # the least change of c from c* meeting g c = r: the minimum-norm solution of g delta = r,
    # by least squares on g itself (the normal equations g g^T would square its condition
    # number: a leg carrying a sliver of load made them lose the force rows at 1e-6)
    delta: Array = np.linalg.lstsq(g, r, rcond=None)[0]
    return (cs + delta).reshape(d, 2)


@dataclass(frozen=True, slots=True)
class Distribution:
    """One distribution, over all legs (zeros for legs out of stance); heading frame."""

    forces: Array  # (legs, 3) F_l, N
    n: Array  # (legs,)
    c: Array  # (legs, 2)
    c_star: Array  # (legs, 2)
    cop_desired: tuple[float, float]  # Eq. (16)
    cop: tuple[float, float]  # realised: sum n_l (x_l, y_l)
    fz: float  # the F_z distributed (after clamping)
    feasible: bool
    iterations: int


def distribute(feet: Array, weights: Array, force: Array, moment: Array, jac_level: list[Array],
               min_fz: float = 1.0, max_fz: float = 1e4, max_push_ratio: float = 1.0) -> Distribution:
    """Foot forces from virtual `force`, `moment` (heading frame, about the body origin) for
    heading-frame `feet` (legs, 3) with stance weights `weights` (legs,) in 0..1; `jac_level`
    the legs' heading-frame Jacobians (for c*). F_z is clamped to min_fz..max_fz."""
    legs = len(weights)
    part = np.flatnonzero(weights > 0.0)
    w = weights[part]
    fz = min(max(float(force[2]), min_fz), max_fz)
    f = np.array((force[0], force[1], fz))
    forces = np.zeros((legs, 3))
    n_all, c_all, cs_all = np.zeros(legs), np.zeros((legs, 2)), np.zeros((legs, 2))
    if len(part) == 0:
        return Distribution(forces, n_all, c_all, cs_all, (0.0, 0.0), (0.0, 0.0), fz, False, 0)
    sw = float(w.sum())
    z = float(w @ feet[part, 2]) / sw
    cop = center_of_pressure(f, moment, z)
    upper = w / sw if sw < 1.0 else w.copy()
    xy = feet[part, :2]
    load = distribute_load(xy, cop, w / sw, upper)
    n = load.n
    c_star = push_targets([jac_level[i] for i in part], max_push_ratio)
    c = push_directions(n, xy, c_star, f[0] / fz, f[1] / fz, float(moment[2]) / fz)
    n_all[part], c_all[part], cs_all[part] = n, c, c_star
    forces[part, 0] = n * fz * c[:, 0]
    forces[part, 1] = n * fz * c[:, 1]
    forces[part, 2] = n * fz
    return Distribution(forces, n_all, c_all, cs_all, cop, load.cop, fz, load.feasible, load.iterations)
