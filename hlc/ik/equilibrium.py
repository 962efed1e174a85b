"""The algebra of minimum actuator strain energy (seed sections 5.3-5.5), for any limb.

Notation of the seed's section 5.1: q (N joint angles), q_mr (the springs' unloaded positions,
the joints' midranges), dq = q - q_mr, K_j = diag(k) (joint stiffnesses), J = dp/dq (M x N),
F (the foot force, M), C_j (joint damping). Minimising 1/2 dq^T K_j dq subject to p(q) = p_d
(Eq. 24) gives the equilibrium Eq. (25), J^T F = K_j dq, and Eq. (26), p(q) = p_d.

Arrays: J is (M, N); the second derivatives H are (M, N, N) with H[k, i, l] =
d^2 p_k / dq_i dq_l.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def range_stiffness(lower: npt.ArrayLike, upper: npt.ArrayLike, k_ref: float = 1.0) -> Array:
    """Joint stiffnesses scaled by joint range (section 5.5): driving any joint from its midrange
    to a limit costs the same strain energy, 1/2 k_i (range_i / 2)^2 = 1/2 k_ref, so
    k_i = k_ref / (range_i / 2)^2 (k_ref in N m when the angles are in rad)."""
    half = (np.asarray(upper, dtype=np.float64) - np.asarray(lower, dtype=np.float64)) / 2.0
    if np.any(half <= 0.0):
        raise ValueError("every joint needs upper > lower")
    return np.asarray(k_ref / half**2, dtype=np.float64)


def foot_force(jac: Array, k: Array, dq: Array) -> Array:
    """Eq. (51): F = (J J^T)^-1 J K_j dq, the foot force of an equilibrium from kinematics alone
    (the least-squares solution of Eq. (25))."""
    jac = np.atleast_2d(jac)
    return np.asarray(np.linalg.solve(jac @ jac.T, jac @ (k * dq)), dtype=np.float64)


def equilibrium_residual(jac: Array, k: Array, dq: Array, free: npt.ArrayLike | None = None) -> float:
    """|J_f^T F - (K_j dq)_f| with F from Eq. (51) over the free joints f (all by default):
    zero exactly when Eq. (25) has a solution, i.e. K_j dq is in the row space of J (Eq. 31/32).
    A joint held at a limit is not free: the limit's reaction balances its share. With no more
    free joints than task DOF the free joints are not redundant and the residual is 0."""
    jac = np.atleast_2d(jac)
    mask = np.ones(jac.shape[1], dtype=bool) if free is None else np.asarray(free, dtype=bool)
    if mask.sum() <= jac.shape[0]:
        return 0.0
    jf = jac[:, mask]
    tau = (k * dq)[mask]
    force = np.linalg.solve(jf @ jf.T, jf @ tau)
    return float(np.linalg.norm(jf.T @ force - tau))


def gamma(hess: Array, force: Array) -> Array:
    """Eq. (47)/(48): Gamma_il = sum_k d^2 p_k / dq_l dq_i F_k (N x N)."""
    return np.asarray(np.einsum("kil,k->il", hess, force), dtype=np.float64)


def mmp_pinv(jac: Array, k: Array, gam: Array) -> tuple[Array, Array]:
    """Eq. (46), the modified Moore-Penrose pseudoinverse of Mussa-Ivaldi and Hogan,
    J* = (K_j - Gamma)^-1 J^T (J (K_j - Gamma)^-1 J^T)^-1, and the force rate of Eq. (50),
    dF/dp = (J (K_j - Gamma)^-1 J^T)^-1. Returns (J*, dF/dp)."""
    jac = np.atleast_2d(jac)
    w = np.linalg.solve(np.diag(k) - gam, jac.T)  # (K_j - Gamma)^-1 J^T
    df = np.linalg.inv(jac @ w)
    return np.asarray(w @ df, dtype=np.float64), np.asarray(df, dtype=np.float64)


def weighted_pinv(jac: Array, c: Array) -> Array:
    """Eq. (44), the minimum joint-space velocity pseudoinverse C_j^-1 J^T (J C_j^-1 J^T)^-1
    (c = the diagonal of C_j)."""
    jac = np.atleast_2d(jac)
    w = jac.T / c[:, None]
    return np.asarray(w @ np.linalg.inv(jac @ w), dtype=np.float64)


def clamp_rate(qdot: Array, q: Array, lower: Array, upper: Array) -> Array:
    """Eq. (40): a joint at (or past) its upper limit cannot move up, one at its lower limit
    cannot move down."""
    out = qdot.copy()
    out[(q >= upper) & (out > 0.0)] = 0.0
    out[(q <= lower) & (out < 0.0)] = 0.0
    return out


def quasi_static_rate(jac: Array, force: Array, k: Array, dq: Array, c: Array) -> Array:
    """Eq. (38): qdot = C_j^-1 (J^T F - K_j dq) (c = the diagonal of C_j)."""
    return np.asarray((np.atleast_2d(jac).T @ force - k * dq) / c, dtype=np.float64)
