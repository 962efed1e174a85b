"""The seed's simple redundant manipulator (SRM, section 5.4, Figures 14-17).

A planar arm of two hinges (theta1 from the horizontal, theta2 relative to link 1, CCW
positive) with one task-space DOF, the horizontal end position (Eq. 27)

    x = l1 cos theta1 + l2 cos(theta1 + theta2),   J = [-(l1 s1 + l2 s12), -l2 s12]   (Eq. 29)

with torsional springs k1, k2 about unloaded angles thetabar (Figure 14). Parameters as the
seed's Figures 15-17: l1 = l2 = 1 (Figure 15), k1 = k2 = 1, thetabar = (pi/2, -pi/2) (Figure 16,
the midranges), reachable joint space 0 < theta1 < pi, -pi < theta2 < 0 (section 5.4, text
before Eq. 33; no structural singularity inside), C_j = identity, the move from the unloaded
position x = 1 to x = -1 (Figure 17).

The equilibria of Eq. (25) lie on phi(theta) = 0 (Eq. 33, the determinant of [J^T, K_j dq]),
two loci in the reachable box: the "primary" one through thetabar and the "secondary" one,
on which the augmented Jacobian J_A = [J; J_phi] (Eq. 34) turns singular once (the arrow of
Figure 16). `trace_loci` finds both by continuation of phi = 0 from every zero of phi on the
box's edges.

The methods of Figure 17 (`quasi_static_path`, `seraji_path`, `min_velocity_path`) and the
exact MMP method (`mmp_path`, Eqs. 46-51, which the seed leaves out of Figure 17 because it
"lies directly along the primary locus"). The gains the seed does not give (K_t of Eq. 39,
K_t and K_phi of Eq. 43, the time steps) are this module's choices, in `SrmParams`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hlc.ik.equilibrium import Array, foot_force, gamma, mmp_pinv, weighted_pinv


@dataclass(frozen=True)
class SrmParams:
    l1: float = 1.0
    l2: float = 1.0
    k1: float = 1.0
    k2: float = 1.0
    bar1: float = math.pi / 2
    bar2: float = -math.pi / 2
    lower: tuple[float, float] = (0.0, -math.pi)  # open box: 0 < theta1 < pi, -pi < theta2 < 0
    upper: tuple[float, float] = (math.pi, 0.0)
    c: tuple[float, float] = (1.0, 1.0)  # C_j = identity (Figure 17)
    x_start: float = 1.0  # the unloaded position's x (Figure 17)
    x_goal: float = -1.0
    # choices of this module (the seed gives none):
    kt_quasi_static: float = 1.0  # K_t of Eq. (39): F = t K_t (x_d - x)
    kt_seraji: float = 1.0  # K_t and K_phi of Eq. (43)
    kphi_seraji: float = 3.0
    dt: float = 2e-3
    t_end: float = 40.0

    @property
    def k(self) -> Array:
        return np.array([self.k1, self.k2])

    @property
    def bar(self) -> Array:
        return np.array([self.bar1, self.bar2])


class Srm:
    """Kinematics, Eq. (33) and the solution methods of the SRM with parameters `p`."""

    def __init__(self, p: SrmParams | None = None) -> None:
        self.p = p or SrmParams()

    # ---- kinematics (Eqs. 27, 29) ----------------------------------------------------------
    def fk(self, th: Array) -> float:
        p = self.p
        return float(p.l1 * math.cos(th[0]) + p.l2 * math.cos(th[0] + th[1]))

    def jac(self, th: Array) -> Array:
        p = self.p
        s1, s12 = math.sin(th[0]), math.sin(th[0] + th[1])
        return np.array([[-(p.l1 * s1 + p.l2 * s12), -p.l2 * s12]])

    def hess(self, th: Array) -> Array:
        """(1, 2, 2): d^2 x / dtheta_i dtheta_l."""
        p = self.p
        c1, c12 = math.cos(th[0]), math.cos(th[0] + th[1])
        return np.array([[[-(p.l1 * c1 + p.l2 * c12), -p.l2 * c12], [-p.l2 * c12, -p.l2 * c12]]])

    # ---- the task constraint of the equilibria (Eqs. 33, 34) ------------------------------
    def phi(self, th: Array) -> float:
        """Eq. (33): det [[J1, k1 dtheta1], [J2, k2 dtheta2]]."""
        j = self.jac(th)[0]
        d = np.asarray(th) - self.p.bar
        return float(j[0] * self.p.k2 * d[1] - j[1] * self.p.k1 * d[0])

    def phi_grad(self, th: Array) -> Array:
        """J_phi of Eq. (34)."""
        j = self.jac(th)[0]
        h = self.hess(th)[0]
        d = np.asarray(th) - self.p.bar
        k1, k2 = self.p.k1, self.p.k2
        return np.array([h[0, 0] * k2 * d[1] - h[1, 0] * k1 * d[0] - j[1] * k1,
                         h[0, 1] * k2 * d[1] - h[1, 1] * k1 * d[0] + j[0] * k2])

    def det_ja(self, th: Array) -> float:
        """det of the augmented Jacobian J_A = [J; J_phi] (Eq. 34)."""
        j = self.jac(th)[0]
        g = self.phi_grad(th)
        return float(j[0] * g[1] - j[1] * g[0])

    def inside(self, th: Array, margin: float = 0.0) -> bool:
        lo, hi = np.array(self.p.lower) + margin, np.array(self.p.upper) - margin
        return bool(np.all(th > lo) and np.all(th < hi))

    def equilibrium_residual(self, th: Array) -> float:
        """|J^T F - K_j dq| with F from Eq. (51): Eq. (25)'s residual at `th`."""
        th = np.asarray(th, dtype=np.float64)
        jac, d = self.jac(th), th - self.p.bar
        force = foot_force(jac, self.p.k, d)
        return float(np.linalg.norm(jac.T @ force - self.p.k * d))

    # ---- loci of Figure 16 ----------------------------------------------------------------
    def _project(self, th: Array) -> Array:
        for _ in range(30):
            g = self.phi_grad(th)
            f = self.phi(th)
            th = th - f * g / float(g @ g)
            if abs(f) < 1e-13:
                break
        return th

    def _trace(self, start: Array, direction: Array, step: float, margin: float) -> list[Array]:
        pts = [start]
        th, prev = start, direction / np.linalg.norm(direction)
        for _ in range(20000):
            g = self.phi_grad(th)
            tan = np.array([-g[1], g[0]]) / float(np.linalg.norm(g))
            if tan @ prev < 0.0:
                tan = -tan
            nxt = self._project(th + step * tan)
            if not self.inside(nxt, margin) or np.linalg.norm(nxt - th) > 3 * step:
                break
            prev, th = nxt - th, nxt
            pts.append(th)
        return pts

    def trace_loci(self, step: float = 0.01, margin: float = 1e-3) -> dict[str, Array]:
        """The loci of phi = 0 (Eq. 33) in the reachable box, each as an (n, 2) polyline:
        "primary" (through thetabar, traced both ways from it) and "secondary" (every other
        locus that meets the box's edges, joined). Returns also "ja_singular", the point(s) of
        the secondary locus where det J_A = 0."""
        bar = self.p.bar
        g = self.phi_grad(bar)
        tan = np.array([-g[1], g[0]])
        a = self._trace(bar, tan, step, margin)
        b = self._trace(bar, -tan, step, margin)
        primary = np.array(b[::-1] + a[1:])
        # zeros of phi on the box's edges, not on the primary locus
        lo, hi = np.array(self.p.lower) + margin, np.array(self.p.upper) - margin
        n = 400
        edges = []
        for fixed_axis in (0, 1):
            for val in (lo[fixed_axis], hi[fixed_axis]):
                free = 1 - fixed_axis
                s = np.linspace(lo[free], hi[free], n)
                pts = np.empty((n, 2))
                pts[:, fixed_axis], pts[:, free] = val, s
                edges.append(pts)
        starts: list[Array] = []
        for pts in edges:
            vals = np.array([self.phi(t) for t in pts])
            for i in np.nonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)[0]:
                t0, t1, v0, v1 = pts[i], pts[i + 1], vals[i], vals[i + 1]
                starts.append(t0 + (t1 - t0) * v0 / (v0 - v1))
        secondary: list[Array] = []
        for s0 in starts:
            if np.min(np.linalg.norm(primary - s0, axis=1)) < 5 * step:
                continue
            if secondary and np.min(np.linalg.norm(np.vstack(secondary) - s0, axis=1)) < 5 * step:
                continue
            centre = (lo + hi) / 2.0
            s0 = self._project(s0)
            gg = self.phi_grad(s0)
            tan = np.array([-gg[1], gg[0]])
            if tan @ (centre - s0) < 0.0:
                tan = -tan
            secondary.extend(self._trace(s0, tan, step, margin))
        sec = np.array(secondary) if secondary else np.empty((0, 2))
        sing = []
        if len(sec) > 1:
            dets = np.array([self.det_ja(t) for t in sec])
            for i in np.nonzero(np.sign(dets[:-1]) * np.sign(dets[1:]) < 0)[0]:
                left, right = sec[i], sec[i + 1]  # bisect on the locus (points projected onto phi = 0)
                d_left = dets[i]
                for _ in range(50):
                    mid = self._project((left + right) / 2.0)
                    d_mid = self.det_ja(mid)
                    if np.sign(d_mid) == np.sign(d_left):
                        left, d_left = mid, d_mid
                    else:
                        right = mid
                sing.append(self._project((left + right) / 2.0))
        return {"primary": primary, "secondary": sec,
                "ja_singular": np.array(sing) if sing else np.empty((0, 2))}

    # ---- the methods of Figure 17 and the exact MMP method ----------------------------------
    def _steps(self) -> int:
        return round(self.p.t_end / self.p.dt)

    def quasi_static_path(self) -> Array:
        """Eqs. (38)-(39) (and the limit rule Eq. 40, never hit here) from thetabar, explicit
        Euler: thetadot = C^-1 (J^T F - K dq), F = t K_t (x_goal - x)."""
        p = self.p
        th, c, k = p.bar.copy(), np.array(p.c), p.k
        lo, hi = np.array(p.lower), np.array(p.upper)
        path = [th.copy()]
        for n in range(self._steps()):
            t = n * p.dt
            force = np.array([t * p.kt_quasi_static * (p.x_goal - self.fk(th))])
            rate = (self.jac(th).T @ force - k * (th - p.bar)) / c
            rate[(th >= hi) & (rate > 0)] = 0.0
            rate[(th <= lo) & (rate < 0)] = 0.0
            th = th + p.dt * rate
            path.append(th.copy())
        return np.array(path)

    def seraji_path(self) -> Array:
        """The simplified Seraji scheme, Eq. (43): thetadot = C^-1 [J^T K_t (x_goal - x) -
        J_phi^T K_phi phi], explicit Euler from thetabar."""
        p = self.p
        th, c = p.bar.copy(), np.array(p.c)
        path = [th.copy()]
        for _ in range(self._steps()):
            rate = (self.jac(th)[0] * p.kt_seraji * (p.x_goal - self.fk(th))
                    - self.phi_grad(th) * p.kphi_seraji * self.phi(th)) / c
            th = th + p.dt * rate
            path.append(th.copy())
        return np.array(path)

    def min_velocity_path(self, steps: int = 400) -> Array:
        """Eqs. (44)-(45): the C_j-weighted Moore-Penrose pseudoinverse along x_d from x_start
        to x_goal in `steps` equal increments (each step also takes out the drift x_d - x)."""
        p = self.p
        th = p.bar.copy()
        path = [th.copy()]
        for xd in np.linspace(p.x_start, p.x_goal, steps + 1)[1:]:
            th = th + weighted_pinv(self.jac(th), np.array(p.c))[:, 0] * (xd - self.fk(th))
            path.append(th.copy())
        return np.array(path)

    def mmp_path(self, steps: int = 400) -> Array:
        """The exact MMP method, Eqs. (46)-(51), from the unloaded position (F = 0): for each
        increment dx of x_d, F from Eq. (51), Gamma from Eq. (47), J* from Eq. (46), and
        theta += J* dx (Eq. 49). Plain Euler integration: no correction back onto the locus, so
        its distance from the primary locus measures the method (and the step)."""
        p = self.p
        th = p.bar.copy()
        path = [th.copy()]
        xs = np.linspace(p.x_start, p.x_goal, steps + 1)
        for dx in np.diff(xs):
            jac = self.jac(th)
            force = foot_force(jac, p.k, th - p.bar)
            jstar, _ = mmp_pinv(jac, p.k, gamma(self.hess(th), force))
            th = th + jstar[:, 0] * dx
            path.append(th.copy())
        return np.array(path)


def distance_to_polyline(points: Array, line: Array) -> Array:
    """Distance of each point (n, d) to the polyline `line` (m, d), any dimension d."""
    a, b = line[:-1], line[1:]
    ab = b - a
    len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(points))
    for n, pt in enumerate(points):
        t = np.clip(np.einsum("ij,ij->i", pt - a, ab) / len2, 0.0, 1.0)
        out[n] = float(np.min(np.linalg.norm(a + t[:, None] * ab - pt, axis=1)))
    return out


def _rows(a: Array, every: int = 1) -> list[list[float]]:
    pts = a[::every]
    if len(a) and (len(a) - 1) % every:
        pts = np.vstack([pts, a[-1:]])
    return [[round(float(v), 6) for v in row] for row in pts]


def srm_study(p: SrmParams | None = None, mmp_steps: int = 2000) -> dict[str, object]:
    """The figures of `robot3 study ik-srm`: the loci of Figure 16, the paths of Figure 17's
    three methods and of the exact MMP method, and how far each ends from the primary locus.

    - `loci`: "primary" / "secondary" polylines (theta1, theta2), rad; `ja_singular`: the
      point(s) of the secondary locus where det J_A = 0 (Figure 16's arrow) with its x.
    - `methods[name]`: `path` (every few points), `final_theta`, `final_x`, `final_phi`
      (Eq. 33), `final_distance_primary` / `final_distance_secondary` (rad, to the polylines),
      `max_distance_primary` (rad, along the path), `ends_on` ("primary" when the final point
      is within 1e-2 rad of the primary locus), `final_equilibrium_residual` (Eq. 25, N m).
    - `mmp`: `max_deviation_from_primary_rad` and `max_abs_phi` along the MMP path (Euler
      steps of Eq. 49 without correction, `mmp_steps` of them), its `max_equilibrium_residual`
      (Eq. 25 with F from Eq. 51), `final_x_error`, and `deviation_vs_steps` (the same
      deviation at 4x and 16x fewer steps: first order in the step).
    """
    srm = Srm(p)
    prm = srm.p
    loci = srm.trace_loci()
    primary, secondary = loci["primary"], loci["secondary"]
    paths = {
        "quasi_static": srm.quasi_static_path(),
        "seraji": srm.seraji_path(),
        "min_joint_velocity": srm.min_velocity_path(),
        "mmp": srm.mmp_path(mmp_steps),
    }
    methods: dict[str, object] = {}
    for name, path in paths.items():
        every = max(1, len(path) // 200)
        dev = distance_to_polyline(path[::every], primary)
        fin = path[-1]
        d_pri = float(distance_to_polyline(fin[None, :], primary)[0])
        d_sec = float(distance_to_polyline(fin[None, :], secondary)[0]) if len(secondary) > 1 else None
        methods[name] = {
            "path": _rows(path, every),
            "final_theta": [float(v) for v in fin],
            "final_x": srm.fk(fin),
            "final_phi": srm.phi(fin),
            "final_distance_primary": d_pri,
            "final_distance_secondary": d_sec,
            "max_distance_primary": float(dev.max()),
            "ends_on": "primary" if d_pri < 1e-2 else ("secondary" if d_sec is not None and d_sec < 1e-2
                                                        else "neither"),
            "final_equilibrium_residual": srm.equilibrium_residual(fin),
        }
    mmp = paths["mmp"]
    dev_mmp = distance_to_polyline(mmp, primary)
    by_steps = {}
    for n in (mmp_steps // 16, mmp_steps // 4, mmp_steps):
        if n >= 1:
            by_steps[str(n)] = float(distance_to_polyline(srm.mmp_path(n), primary).max())
    sing = loci["ja_singular"]
    return {
        "params": {"l1": prm.l1, "l2": prm.l2, "k1": prm.k1, "k2": prm.k2,
                   "theta_bar": [prm.bar1, prm.bar2], "c_j": list(prm.c),
                   "theta1_range": [prm.lower[0], prm.upper[0]],
                   "theta2_range": [prm.lower[1], prm.upper[1]],
                   "x_start": prm.x_start, "x_goal": prm.x_goal,
                   "kt_quasi_static": prm.kt_quasi_static, "kt_seraji": prm.kt_seraji,
                   "kphi_seraji": prm.kphi_seraji, "dt": prm.dt, "t_end": prm.t_end,
                   "mmp_steps": mmp_steps},
        "loci": {"primary": _rows(primary, 2), "secondary": _rows(secondary, 2)},
        "ja_singular": [{"theta": [float(v) for v in s], "x": srm.fk(s)} for s in sing],
        "methods": methods,
        "mmp": {
            "max_deviation_from_primary_rad": float(dev_mmp.max()),
            "max_abs_phi": float(max(abs(srm.phi(t)) for t in mmp)),
            "max_equilibrium_residual": float(max(srm.equilibrium_residual(t) for t in mmp)),
            "final_x_error": abs(srm.fk(mmp[-1]) - prm.x_goal),
            "deviation_vs_steps": by_steps,
        },
    }
