"""Offline inverse kinematics tables over each leg's walking workspace (seed sections 5.7-5.8).

The seed solved the left front leg's minimum strain energy IK at 152 foot positions of a
2-inch Cartesian grid over its whole reachable box, then trained the network of section 5.7 on
them. Here every leg gets a table on a much finer grid (default 7.5 mm) over its *walking*
workspace:

Region (`WorkspaceBox`): a box centred on the leg's standing foot position (the default
standing pose of `kinematics.geometry.standing_angle`, 0.20 m below the shoulder), half-sides
`HALF_XY_M` = 0.14 m (5.5 in) in x and y and `HALF_Z_M` = 0.07 m (2.75 in) in z, i.e. 11 x 11
x 5.5 in. It holds the seed's test paths (Figures 20-21: a 5-inch radius circle and a 7 x 7
inch square in the x-y plane 6 inches below the shoulder, centred on the standing foot) with
half an inch to spare, and the gait's stance and swing (`hlc.gait`: 0.12 m stance, 0.05 m lift).
Coordinates are the body frame of `kinematics.legs` (foot centre, m); the shoulders sit at
z = 0, so "6 inches below the shoulder" is z = -0.1524 m.

Solver: the exact minimum strain energy equilibrium, Eqs. (25)-(26), by continuation. The grid
point nearest the standing foot is solved by the MMP method (`strain_energy.mmp`, Eqs. 46-51:
exact, integrable, from the unloaded position q_mr, so on the primary locus); every other point
is reached breadth-first from an already-solved neighbour (one grid step away) by the Newton
solve of Eqs. (25)-(26) that `mmp` uses for its own corrections. A step of 7.5 mm is one
corrected MMP step, so the table follows the primary locus with errors of ~1e-10 m. Why not
the quasi-static method? Section 5.8: inside the joint range it converges to the same primary
locus solutions as MMP (so the tables agree), it is ~100x slower, and it can stall at the
fringe (`strain_energy.quasi_static`'s docstring). Where the primary locus leaves the joint
range, the quasi-static method slides along the limit instead, a kinked mapping three
sigmoids per joint cannot follow; those points are dropped from the table (counted as
`out_of_range`) - the robot's reachable walking workspace is taken as the set where the
minimum strain energy posture lies inside the joint limits. Points where Newton fails (beyond
the leg's reach, or next to a singular stretched leg) are dropped too (`unreachable`).
Continuation still passes through out-of-range points (the locus is smooth there), but never
through unreachable ones.

Rear legs (3 joints) are not redundant: the same Newton solve reduces to position-only
Newton, continued from the neighbour's solution (the closed form's branch nearest it).

Tables are cached as .npz (`save` / `load`), keyed by leg, box, spacing and joint limits.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from hlc.ik.equilibrium import foot_force
from hlc.ik.strain_energy import BoolArray, LegModel, mmp, newton_equilibrium
from kinematics.geometry import standing_angle

Array = npt.NDArray[np.float64]
Progress = Callable[[int, int | None], None]

INCH_M = 0.0254
HALF_XY_M = 0.14  # 5.5 in
HALF_Z_M = 0.07  # 2.75 in
DEFAULT_SPACING_M = 0.0075
TOL_M = 1e-7  # foot error of a table entry
TABLE_VERSION = 1


@dataclass(frozen=True)
class WorkspaceBox:
    """An axis-aligned box of foot positions (body frame, m)."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]

    @property
    def lo(self) -> Array:
        return np.asarray(self.centre, dtype=np.float64) - np.asarray(self.half, dtype=np.float64)

    @property
    def hi(self) -> Array:
        return np.asarray(self.centre, dtype=np.float64) + np.asarray(self.half, dtype=np.float64)

    def axes(self, spacing_m: float, offset: float = 0.0) -> list[Array]:
        """Grid coordinates along x, y, z: from lo + offset * spacing in steps of `spacing_m`,
        not past hi (offset 0.5 = the cell centres of the offset-0 grid)."""
        if not spacing_m > 0.0:
            raise ValueError(f"spacing must be > 0, got {spacing_m}")
        out = []
        for lo, hi in zip(self.lo, self.hi, strict=True):
            n = math.floor((hi - lo) / spacing_m - offset + 1e-9) + 1
            out.append(lo + (offset + np.arange(n)) * spacing_m)
        return out


def standing_foot(leg: LegModel) -> Array:
    """The foot position of the leg's default standing pose."""
    return leg.fk(np.array([standing_angle(leg.name, k) for k in leg.kinds]))


def walking_box(leg: LegModel) -> WorkspaceBox:
    """The region of the module doc: standing foot +- (5.5, 5.5, 2.75) in."""
    c = standing_foot(leg)
    return WorkspaceBox((float(c[0]), float(c[1]), float(c[2])), (HALF_XY_M, HALF_XY_M, HALF_Z_M))


@dataclass(frozen=True)
class IKTable:
    """One leg's table: the kept points (inside the joint range), their joint angles, and the
    counts of what was dropped."""

    leg: str
    kinds: tuple[str, ...]
    spacing_m: float
    offset: float
    box: WorkspaceBox
    lower: Array
    upper: Array
    p: Array  # (P, 3) foot positions actually reached (the seed trained on achieved positions)
    q: Array  # (P, n) joint angles
    jac: Array  # (P, 3, n) foot Jacobians at q
    grid_points: int
    out_of_range: int
    unreachable: int

    @property
    def n(self) -> int:
        return len(self.kinds)

    def summary(self) -> dict[str, object]:
        return {"leg": self.leg, "spacing_mm": round(self.spacing_m * 1e3, 3),
                "grid_points": self.grid_points,
                "kept": len(self.p), "out_of_range": self.out_of_range, "unreachable": self.unreachable,
                "box_lo_m": [round(v, 4) for v in self.box.lo.tolist()],
                "box_hi_m": [round(v, 4) for v in self.box.hi.tolist()]}


def build_table(leg: LegModel, spacing_m: float = DEFAULT_SPACING_M, *, box: WorkspaceBox | None = None,
                offset: float = 0.0, progress: Progress | None = None) -> IKTable:
    """The leg's table over `box` (default `walking_box`) at `spacing_m` (see the module doc)."""
    box = walking_box(leg) if box is None else box
    ax = box.axes(spacing_m, offset)
    shape = tuple(len(a) for a in ax)
    total = int(np.prod(shape))
    if total == 0:
        raise ValueError("the grid is empty (spacing larger than the box?)")
    grid = np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1)  # shape + (3,)
    q_all = np.full((*shape, leg.n), np.nan)
    state = np.zeros(shape, dtype=np.int8)  # 0 unvisited, 1 solved, 2 failed
    free: BoolArray = np.ones(leg.n, dtype=bool)
    start_foot = standing_foot(leg)
    start = np.unravel_index(int(np.argmin(np.linalg.norm(grid - start_foot, axis=-1))), shape)
    first = mmp(leg, grid[start], tol_m=TOL_M)
    if not first.converged:
        raise RuntimeError(f"{leg.name}: MMP did not reach the grid point {grid[start]} "
                           "near the standing foot")
    q_all[start] = first.q
    state[start] = 1
    queue: deque[tuple[int, ...]] = deque([tuple(int(i) for i in start)])
    done = 1
    steps = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    while queue:
        cur = queue.popleft()
        q0 = q_all[cur]
        for d in steps:
            nb = (cur[0] + d[0], cur[1] + d[1], cur[2] + d[2])
            if not all(0 <= nb[i] < shape[i] for i in range(3)) or state[nb]:
                continue
            target = grid[nb]
            q, ok = _solve_from(leg, target, q0, free)
            done += 1
            if ok:
                q_all[nb] = q
                state[nb] = 1
                queue.append(nb)
            else:
                state[nb] = 2
            if progress is not None and done % 200 == 0:
                progress(done, total)
    if progress is not None:
        progress(total, total)
    solved = state == 1
    q_flat = q_all[solved]
    inside = np.all((q_flat >= leg.lower - 1e-12) & (q_flat <= leg.upper + 1e-12), axis=1)
    q_in = q_flat[inside]
    p_in = np.array([leg.fk(q) for q in q_in]).reshape(-1, 3)
    jac = np.array([leg.jacobian(q) for q in q_in]).reshape(-1, 3, leg.n)
    return IKTable(leg=leg.name, kinds=leg.kinds, spacing_m=spacing_m, offset=offset, box=box,
                   lower=leg.lower.copy(), upper=leg.upper.copy(), p=p_in, q=q_in, jac=jac,
                   grid_points=total, out_of_range=int((~inside).sum()),
                   unreachable=int(total - solved.sum()))


def _solve_from(leg: LegModel, target: Array, q0: Array, free: BoolArray) -> tuple[Array, bool]:
    """Eqs. (25)-(26) at `target` by Newton from a neighbour's solution q0."""
    try:
        force = foot_force(leg.jacobian(q0), leg.k, q0 - leg.q_mr) if leg.redundant else np.zeros(3)
        q, _, _ = newton_equilibrium(leg, target, q0, force, free, TOL_M)
    except np.linalg.LinAlgError:
        return q0, False
    if not np.all(np.isfinite(q)):
        return q0, False
    if float(np.linalg.norm(leg.fk(q) - target)) > 10 * TOL_M:
        return q0, False
    if float(np.max(np.abs(q - q0))) > 0.5:  # jumped to another branch: not a continuation
        return q0, False
    return q, True


# ---- cache -----------------------------------------------------------------------------------
def save(tables: Iterable[IKTable], path: str | Path) -> None:
    """All tables in one .npz (arrays per leg under '<leg>/<name>')."""
    arrays: dict[str, npt.NDArray[np.generic]] = {"version": np.array(TABLE_VERSION)}
    for t in tables:
        pre = f"{t.leg}/"
        arrays[pre + "kinds"] = np.array(t.kinds)
        arrays[pre + "meta"] = np.array([t.spacing_m, t.offset, *t.box.centre, *t.box.half,
                                         t.grid_points, t.out_of_range, t.unreachable], dtype=np.float64)
        for name in ("lower", "upper", "p", "q", "jac"):
            arrays[pre + name] = getattr(t, name)
    np.savez_compressed(Path(path), **arrays)  # type: ignore[arg-type]


def load(path: str | Path) -> dict[str, IKTable]:
    """The tables `save` wrote (ValueError when the file is not one)."""
    with np.load(Path(path), allow_pickle=False) as z:
        if "version" not in z.files or int(z["version"]) != TABLE_VERSION:
            raise ValueError(f"{path}: not an IK table file of version {TABLE_VERSION}")
        legs = sorted({k.split("/")[0] for k in z.files if "/" in k})
        out: dict[str, IKTable] = {}
        for leg in legs:
            m = z[f"{leg}/meta"]
            box = WorkspaceBox((float(m[2]), float(m[3]), float(m[4])),
                               (float(m[5]), float(m[6]), float(m[7])))
            out[leg] = IKTable(leg=leg, kinds=tuple(str(k) for k in z[f"{leg}/kinds"]), spacing_m=float(m[0]),
                               offset=float(m[1]), box=box, lower=z[f"{leg}/lower"], upper=z[f"{leg}/upper"],
                               p=z[f"{leg}/p"], q=z[f"{leg}/q"], jac=z[f"{leg}/jac"],
                               grid_points=int(m[8]), out_of_range=int(m[9]), unreachable=int(m[10]))
    return out


def matches(table: IKTable, leg: LegModel, spacing_m: float, offset: float) -> bool:
    """Whether a cached table was built for this leg, grid and joint range."""
    box = walking_box(leg)
    return (table.kinds == leg.kinds and abs(table.spacing_m - spacing_m) < 1e-12
            and abs(table.offset - offset) < 1e-12
            and np.allclose(table.box.centre, box.centre, atol=1e-12)
            and np.allclose(table.box.half, box.half, atol=1e-12)
            and np.array_equal(table.lower, leg.lower) and np.array_equal(table.upper, leg.upper))


def tables_for(legs: dict[str, LegModel], spacing_m: float, offset: float = 0.0, *,
               cache: str | Path | None = None, progress: Callable[[str], Progress | None] | None = None,
               ) -> dict[str, IKTable]:
    """Every leg's table, from `cache` when it holds a matching one (rebuilt and rewritten
    otherwise). `progress(leg)` gives the callback of that leg's build."""
    cached: dict[str, IKTable] = {}
    if cache is not None and Path(cache).exists():
        try:
            cached = load(cache)
        except (ValueError, OSError, KeyError):
            cached = {}
    out: dict[str, IKTable] = {}
    rebuilt = False
    for name, leg in legs.items():
        t = cached.get(name)
        if t is None or not matches(t, leg, spacing_m, offset):
            t = build_table(leg, spacing_m, offset=offset, progress=progress(name) if progress else None)
            rebuilt = True
        out[name] = t
    if cache is not None and rebuilt:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        save(out.values(), cache)
    return out


def in_range_along(leg: LegModel, pts: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """For each point of a path (P, 3), whether its minimum strain energy solution exists and
    lies inside the joint range (continuation along the path from MMP at a start point)."""
    pts = np.asarray(pts, dtype=np.float64)
    ok = np.zeros(len(pts), dtype=bool)
    free: BoolArray = np.ones(leg.n, dtype=bool)
    q: Array | None = None
    for i, p in enumerate(pts):
        if q is None:
            first = mmp(leg, p, tol_m=TOL_M)
            if not first.converged:
                continue
            q, good = first.q, True
        else:
            q_new, good = _solve_from(leg, p, q, free)
            if good:
                q = q_new
        ok[i] = good and leg.within(q, 1e-12)
    return ok
