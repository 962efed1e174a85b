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

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hlc.posture import distribution_kernels as kernels
from hlc.posture.distribution_kernels import COP_TOL_M, PHASE1_REGULARISATION

Array = npt.NDArray[np.float64]

__all__ = ["COP_TOL_M", "PHASE1_REGULARISATION", "Distribution", "LoadResult", "QpResult", "active_set_qp",
           "center_of_pressure", "distribute", "distribute_load", "distribute_padded", "push_directions",
           "push_targets"]

MAX_JOINTS = 5  # per leg: the width of the padded Jacobians the compiled distribution takes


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
    descent and the point is optimal. Compiled: `distribution_kernels.active_set_qp`."""
    x, iterations, converged = kernels.active_set_qp(
        _f64(h), _f64(g), _f64(a), _f64(b), _f64(lo), _f64(hi), _f64(x0), int(max_iter), float(tol))
    return QpResult(x, int(iterations), bool(converged))


def center_of_pressure(force: Array, moment: Array, z: float) -> tuple[float, float]:
    """Eq. (16): (x_cop, y_cop) of the virtual leg producing `force`, `moment` (F_z > 0)."""
    x, y = kernels.center_of_pressure(float(force[0]), float(force[1]), float(force[2]),
                                      float(moment[0]), float(moment[1]), float(z))
    return float(x), float(y)


@dataclass(frozen=True, slots=True)
class LoadResult:
    n: Array  # (d,) responsibilities of the participating legs
    cop: tuple[float, float]  # the COP they realise (the desired one when feasible)
    feasible: bool
    iterations: int
    converged: bool = True  # both active-set solves met their optimality test


def distribute_load(xy: Array, cop: tuple[float, float], n_star: Array, upper: Array) -> LoadResult:
    """Minimise E_n (Eq. 17) under sum n = 1, the COP rows and 0 <= n <= upper (module doc):
    the equality-only solution if it is within the bounds, else phase 1 and the active set."""
    n, ax, ay, feasible, iterations, converged = kernels.distribute_load(
        _f64(xy), float(cop[0]), float(cop[1]), _f64(n_star), _f64(upper))
    return LoadResult(n, (float(ax), float(ay)), bool(feasible), int(iterations), bool(converged))


def push_targets(jac_level: list[Array], max_ratio: float) -> Array:
    """(d, 2) c*: per leg the (c_x, c_y) minimising |J^T (c_x, c_y, 1)|^2, J the heading-frame
    foot Jacobian (3 x n_l) = C_h J_body; capped at |c*| <= max_ratio."""
    jac, joints = _padded(jac_level)
    result: Array = kernels.push_targets(jac, joints, float(max_ratio))
    return result


def push_directions(n: Array, xy: Array, c_star: Array, fx_fz: float, fy_fz: float, mz_fz: float) -> Array:
    """(d, 2) c minimising E_c (Eq. 18) under rows 1, 2 and 5 of Eq. (8) (module doc): the
    minimum-norm least-squares change of c* on those rows themselves (the normal equations
    g g^T would square their condition number: a leg carrying a sliver of load made them lose
    the force rows at 1e-6)."""
    result: Array = kernels.push_directions(_f64(n), _f64(xy), _f64(c_star), float(fx_fz), float(fy_fz),
                                            float(mz_fz))
    return result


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
    the legs' heading-frame Jacobians (for c*). F_z is clamped to min_fz..max_fz. One compiled
    call (`distribution_kernels.distribute`)."""
    jac, joints = _padded(jac_level)
    return distribute_padded(feet, weights, force, moment, jac, joints, min_fz, max_fz, max_push_ratio)


def distribute_padded(feet: Array, weights: Array, force: Array, moment: Array, jac: Array,
                      joints: npt.NDArray[np.int64], min_fz: float = 1.0, max_fz: float = 1e4,
                      max_push_ratio: float = 1.0) -> Distribution:
    """`distribute` with the Jacobians already padded: `jac` (legs, 3, >= max joints), leg i's
    own columns the first `joints[i]` (the rest are not read); float64 contiguous arrays."""
    forces, n, c, c_star, cop_d, cop, fz, feasible, iterations = kernels.distribute(
        _f64(feet), _f64(weights), _f64(force), _f64(moment), _f64(jac), joints, float(min_fz),
        float(max_fz), float(max_push_ratio))
    return Distribution(forces, n, c, c_star, (float(cop_d[0]), float(cop_d[1])),
                        (float(cop[0]), float(cop[1])), float(fz), bool(feasible), int(iterations))


def _f64(values: npt.ArrayLike) -> Array:
    return np.ascontiguousarray(values, dtype=np.float64)


def _padded(jac_level: list[Array]) -> tuple[Array, npt.NDArray[np.int64]]:
    """The legs' (3, n_l) Jacobians as one (legs, 3, MAX_JOINTS) array and their n_l."""
    jac = np.zeros((len(jac_level), 3, MAX_JOINTS))
    joints = np.empty(len(jac_level), dtype=np.int64)
    for i, j in enumerate(jac_level):
        joints[i] = j.shape[1]
        jac[i, :, : j.shape[1]] = j
    return jac, joints
