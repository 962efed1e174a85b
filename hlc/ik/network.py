"""The single-hidden-layer inverse kinematics network of seed section 5.7, trained with numpy.

Form (Eq. 55), per leg with N joints and H = 3 N hidden sigmoid neurons ("three of these
neurons for each joint-space DOF"), inputs and outputs scaled to +-1 as the seed does:

    s = (p_foot/d - c_in) / h_in                       (input scaling, c/h from the table's box)
    net = W_I [s; 1]                                   (H x 4: the offsets are the 4th column)
    y = W_O sig(net),  sig(x) = 1 / (1 + exp(-x))      (N x H, no output bias, as Eq. 55)
    q = c_out + h_out * y                              (output rescaling to joint angles)

Folding the scalings into the weight layers gives exactly Eq. (55) (plus the constant rescale
offset c_out). Its derivative, Eq. (56)-(58), is the approximate pseudoinverse

    J* = dq/dp = diag(h_out) W_O DSIG(net) W_I' diag(1 / h_in)   (N x 3, rad/m)

with W_I' the first three columns of W_I. `IKNetwork.forward` / `pinv` evaluate both for one
point or a batch.

Training (`train`): Levenberg-Marquardt, deterministic for its seed: `starts` random initial
weights are scouted on a subset of the table, the `polish` cheapest trained fully, and the one
with the least median foot error over the training points kept. The seed fitted the joint
angles by back-propagation; here the residual per point is first the joint error weighted by
the table's own foot Jacobian, J_i h_out (y - y_i) in mm (the linearised foot error), then,
given the leg's kinematics, the true foot error FK(q(p)) - p in mm, each plus `joint_weight`
times the scaled joint error (which keeps the null-space motion near the minimum strain energy
solution), then reweighted rounds toward least absolute foot error (and optionally on toward
the median). `joint_weight` alone (`foot_weight = 0`) is the seed's pure joint-angle fit.
`neurons_per_joint` other than 3 is an option beyond the seed's form.

File (`save` / `load`): JSON `{"format": "robot3-ik-network", "version": 1, "legs": {leg:
{...}}, "meta": {...}}`, each leg with the joint range its table was built for (`lower_rad`,
`upper_rad`) and the rest of the leg model it was trained for (`trained_for`, see
`leg_record`: link geometry, joint stiffnesses, ...; both optional when reading); `load`
checks every field (shapes, finiteness, the leg's joint kinds) and raises `NetworkFileError`
naming the file and the problem. Where a network is used (`robot3 ik eval`, the network
run-time IK), `check_trained_for` refuses one whose record differs from the config's legs,
naming the leg and the quantity. The config key `hlc.ik.weights` names the file ("" = none);
the packaged config names `config/robot3_ik.json`, the network trained for it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from hlc.ik.strain_energy import LegModel
    from hlc.ik.tables import IKTable

Array = npt.NDArray[np.float64]
FORMAT = "robot3-ik-network"
VERSION = 1
SEED_NEURONS_PER_JOINT = 3
ROBUST_POINTS_PER_WEIGHT = 20  # the reweighted rounds need this many table points per weight
# a recorded quantity matches the config's within this (m, rad; relative for the stiffnesses):
# the file's JSON floats round-trip exactly, so only a real change of the leg exceeds it
RECORD_TOL = 1e-9
Record = Mapping[str, tuple[float, ...]]
SHIPPED = "robot3_ik.json"  # the network trained for the packaged config, beside it


def shipped_path() -> Path:
    """The network shipped with the package, trained for the packaged `config/robot3.toml`
    (whose `hlc.ik.weights` names it)."""
    from config.loader import packaged_config_dir

    return packaged_config_dir() / SHIPPED


class NetworkFileError(ValueError):
    """A network file that cannot be used (named, with the reason)."""


def sig(x: Array) -> Array:
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * x)), dtype=np.float64)  # = 1/(1+exp(-x)), no overflow


@dataclass(frozen=True)
class IKNetwork:
    leg: str
    kinds: tuple[str, ...]
    w_in: Array  # (H, 4), on scaled inputs
    w_out: Array  # (N, H), to scaled outputs
    in_centre: Array  # (3,) m
    in_half: Array  # (3,) m
    out_centre: Array  # (N,) rad
    out_half: Array  # (N,) rad
    # the joint range the table was built for (rad), when the file says: a network trained for
    # another range gives postures for that one (`check_trained_for` refuses it where it is used)
    joint_range: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    # the rest of the leg model it was trained for (`leg_record`), when the file says
    trained_for: Record | None = None

    @property
    def n(self) -> int:
        return len(self.kinds)

    @property
    def hidden(self) -> int:
        return int(self.w_in.shape[0])

    def _net(self, p: npt.ArrayLike) -> tuple[Array, bool]:
        p = np.asarray(p, dtype=np.float64)
        one = p.ndim == 1
        s = (np.atleast_2d(p) - self.in_centre) / self.in_half
        return s @ self.w_in[:, :3].T + self.w_in[:, 3], one

    def forward(self, p: npt.ArrayLike) -> Array:
        """Joint angles (N,) for a foot position (3,), or (P, N) for (P, 3) (Eq. 55)."""
        net, one = self._net(p)
        q = self.out_centre + self.out_half * (sig(net) @ self.w_out.T)
        return q[0] if one else q

    def pinv(self, p: npt.ArrayLike) -> Array:
        """The approximate pseudoinverse J* = dq/dp (N, 3) at a desired foot position, or
        (P, N, 3) for (P, 3) (Eq. 58)."""
        net, one = self._net(p)
        s = sig(net)
        ds = s * (1.0 - s)  # dsig, the diagonal of DSIG (Eq. 57)
        wi = self.w_in[:, :3] / self.in_half  # W_I' with the input scaling folded in
        js = np.einsum("jh,ph,hk->pjk", self.w_out, ds, wi) * self.out_half[None, :, None]
        return np.asarray(js[0] if one else js, dtype=np.float64)

    def velocity(self, p: npt.ArrayLike, pdot: npt.ArrayLike) -> Array:
        """Joint rates for a desired foot velocity (Eq. 56)."""
        return np.asarray(self.pinv(p) @ np.asarray(pdot, dtype=np.float64), dtype=np.float64)

    # ---- file form ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = {"kinds": list(self.kinds), "hidden": self.hidden,
             "w_in": self.w_in.tolist(), "w_out": self.w_out.tolist(),
             "in_centre_m": self.in_centre.tolist(), "in_half_m": self.in_half.tolist(),
             "out_centre_rad": self.out_centre.tolist(), "out_half_rad": self.out_half.tolist()}
        if self.joint_range is not None:
            d["lower_rad"], d["upper_rad"] = list(self.joint_range[0]), list(self.joint_range[1])
        if self.trained_for is not None:
            d["trained_for"] = {key: list(v) for key, v in self.trained_for.items()}
        return d

    @classmethod
    def from_dict(cls, leg: str, d: Any) -> IKNetwork:
        """Checked: raises ValueError naming the first bad field."""
        if not isinstance(d, dict):
            raise ValueError(f"leg {leg}: expected an object")
        kinds = d.get("kinds")
        if not isinstance(kinds, list) or not kinds or not all(isinstance(k, str) for k in kinds):
            raise ValueError(f"leg {leg}: 'kinds' must be a non-empty list of joint kinds")
        n = len(kinds)
        hidden = d.get("hidden")
        if not isinstance(hidden, int) or isinstance(hidden, bool) or not 1 <= hidden <= 1000:
            raise ValueError(f"leg {leg}: 'hidden' must be an integer 1..1000")

        def arr(key: str, shape: tuple[int, ...], positive: bool = False) -> Array:
            if key not in d:
                raise ValueError(f"leg {leg}: missing '{key}'")
            try:
                a = np.array(d[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"leg {leg}: '{key}' must be numbers of shape {shape}") from None
            if a.shape != shape:
                raise ValueError(f"leg {leg}: '{key}' has shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"leg {leg}: '{key}' has non-finite values")
            if positive and not np.all(a > 0):
                raise ValueError(f"leg {leg}: '{key}' must be > 0")
            return a

        joint_range = None
        if "lower_rad" in d or "upper_rad" in d:  # optional: files before it have none
            lower, upper = arr("lower_rad", (n,)), arr("upper_rad", (n,))
            joint_range = (tuple(lower.tolist()), tuple(upper.tolist()))
        return cls(leg=leg, kinds=tuple(kinds), w_in=arr("w_in", (hidden, 4)),
                   w_out=arr("w_out", (n, hidden)),
                   in_centre=arr("in_centre_m", (3,)), in_half=arr("in_half_m", (3,), True),
                   out_centre=arr("out_centre_rad", (n,)), out_half=arr("out_half_rad", (n,), True),
                   joint_range=joint_range, trained_for=_record_from(leg, d.get("trained_for")))

    def mirrored(self, leg: str) -> IKNetwork:
        """The network of the mirror-image leg (y -> -y; joint angles mean the same motion on
        both sides, `kinematics.geometry.joint_axis`)."""
        w_in = self.w_in.copy()
        w_in[:, 1] *= -1.0
        c = self.in_centre.copy()
        c[1] *= -1.0
        # the record is the other leg's (its shoulder is on the other side): `stamped` gives its own
        return IKNetwork(leg, self.kinds, w_in, self.w_out.copy(), c, self.in_half.copy(),
                         self.out_centre.copy(), self.out_half.copy(), self.joint_range)


def _record_from(leg: str, d: Any) -> Record | None:
    """The `trained_for` object of a file's leg, checked (None when the file has none)."""
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ValueError(f"leg {leg}: 'trained_for' must be an object")
    out: dict[str, tuple[float, ...]] = {}
    for key, v in d.items():
        if (not isinstance(v, list) or not v
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)):
            raise ValueError(f"leg {leg}: 'trained_for.{key}' must be a non-empty list of numbers")
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"leg {leg}: 'trained_for.{key}' has non-finite values")
        out[key] = tuple(float(x) for x in v)
    return out


# ---- what a network was trained for ----------------------------------------------------------
# the quantities of `leg_record`, with the words and unit an error message names them by
RECORD_LABELS = {
    "shoulder_m": ("shoulder position (x, y)", "m"),
    "link_lengths_m": ("link lengths (coxa, femur, tibia)", "m"),
    "femur_offset_rad": ("femur offset", "rad"),
    "stiffness_n_m_rad": ("joint stiffnesses", "N m/rad"),
    "spring_rest_rad": ("springs' unloaded angles", "rad"),
    "foot_at_midrange_m": ("foot position at the midrange posture", "m"),
}


# these follow from the joint range and the geometry: named only when neither differs (then
# the code that computes them from those changed), so a message names the cause, not its echoes
DERIVED = frozenset({"stiffness_n_m_rad", "spring_rest_rad", "foot_at_midrange_m"})


def leg_record(leg: LegModel) -> dict[str, tuple[float, ...]]:
    """Everything besides the joint kinds and range (recorded on their own) that a leg's table,
    hence its network, depends on: the chain's geometry (`kinematics.geometry`, which
    `kinematics.legs` builds the leg from), the joint stiffnesses and the springs' unloaded
    angles whose strain energy the table's postures minimise (`strain_energy.LegModel`), and the
    foot at the midrange posture, which also catches a change of the chain's formulas. Stored
    in the file as `trained_for`; `check_trained_for` compares it with the config's legs."""
    from kinematics.geometry import FEMUR_OFFSET_RAD, leg_geometry, side_of

    g = leg_geometry(leg.name)
    return {"shoulder_m": (g.shoulder_x_m, side_of(leg.name) * g.shoulder_y_m),
            "link_lengths_m": (g.coxa_m, g.femur_m, g.tibia_m),
            "femur_offset_rad": (FEMUR_OFFSET_RAD,),
            "stiffness_n_m_rad": tuple(leg.k.tolist()),
            "spring_rest_rad": tuple(leg.q_mr.tolist()),
            "foot_at_midrange_m": tuple(leg.fk(leg.q_mr).tolist())}


def stamped(net: IKNetwork, leg: LegModel) -> IKNetwork:
    """`net` with the record of the leg model it was trained for (`leg_record`); the network's
    joints and joint range must be the leg's (ValueError otherwise: it was trained for another)."""
    if net.leg != leg.name or net.kinds != leg.kinds:
        raise ValueError(f"leg {leg.name}: the network is leg {net.leg}'s with joints {net.kinds}, "
                         f"expected leg {leg.name}'s {leg.kinds}")
    if net.joint_range is None or not _same(net.joint_range[0], leg.lower) \
            or not _same(net.joint_range[1], leg.upper):
        raise ValueError(f"leg {leg.name}: the network's joint range {net.joint_range} is not the leg's "
                         f"{leg.lower.tolist()}..{leg.upper.tolist()}")
    return replace(net, trained_for=leg_record(leg))


def _same(a: npt.ArrayLike, b: npt.ArrayLike, rtol: float = 0.0) -> bool:
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return x.shape == y.shape and bool(np.allclose(x, y, rtol=rtol, atol=RECORD_TOL))


def _show(v: npt.ArrayLike, digits: int) -> str:
    return "[" + ", ".join(f"{x:.{digits}g}" for x in np.asarray(v, dtype=np.float64).ravel()) + "]"


def _shown(a: npt.ArrayLike, b: npt.ArrayLike) -> tuple[str, str]:
    """Both values printed with enough digits that they read differently (5 when they are equal)."""
    for digits in (5, 9, 17):
        sa, sb = _show(a, digits), _show(b, digits)
        if sa != sb:
            return sa, sb
    return _show(a, 5), _show(b, 5)


def record_differences(net: IKNetwork, leg: LegModel) -> list[str] | None:
    """What differs between the leg model `net` was trained for and `leg`, in words ("the link
    lengths ... m, the config's are ... m"); empty when nothing does, None when the file does
    not say (a file from before the record)."""
    if net.joint_range is None or net.trained_for is None:
        return None
    out: list[str] = []
    derived: list[str] = []
    if not (_same(net.joint_range[0], leg.lower) and _same(net.joint_range[1], leg.upper)):
        lo, clo = _shown(net.joint_range[0], leg.lower)
        hi, chi = _shown(net.joint_range[1], leg.upper)
        out.append(f"the joint range {lo}..{hi} rad, the config's is {clo}..{chi} rad")
    for key, now in leg_record(leg).items():
        words, unit = RECORD_LABELS[key]
        was = net.trained_for.get(key)
        if was is None:
            out.append(f"no {words} (the file does not say)")
        elif not _same(was, now, rtol=RECORD_TOL if key == "stiffness_n_m_rad" else 0.0):
            a, b = _shown(was, now)
            said = f"the {words} {a} {unit}, the config's are {b} {unit}"
            (derived if key in DERIVED else out).append(said)
    return out or derived


def _retrain(path: Path) -> str:
    """What to do about a stale file. The shipped network stays the packaged Robot 3's: a config
    of other legs gets its own file rather than a retrained package file."""
    if path.exists() and path.resolve() == shipped_path().resolve():
        return ("it is the network shipped for the packaged Robot 3: train one for this config "
                "(`robot3 ik train --out ik_weights.json`) and name it in hlc.ik.weights")
    return f"retrain it (`robot3 ik train --out {path}`)"


def check_trained_for(path: str | Path, nets: Mapping[str, IKNetwork], legs: Mapping[str, LegModel]) -> None:
    """Refuse (NetworkFileError naming the file, the leg and what differs) a file whose networks
    were trained for other legs than the config's: each of `legs` that the file has must have
    the joints, the joint range and the `leg_record` it was trained for."""
    retrain = _retrain(Path(path))
    for name, leg in legs.items():
        net = nets.get(name)
        if net is None:
            continue
        if net.kinds != leg.kinds:
            raise NetworkFileError(f"IK network file {path}: leg {name} has joints {net.kinds}, "
                                   f"the config's are {leg.kinds}; {retrain}")
        if net.joint_range is None:
            raise NetworkFileError(f"IK network file {path}: leg {name} does not say which joint "
                                   f"range it was trained for; {retrain}")
        diff = record_differences(net, leg)
        if diff is None:
            raise NetworkFileError(f"IK network file {path}: leg {name} does not say which leg model "
                                   f"(geometry, stiffnesses) it was trained for; {retrain}")
        if diff:
            raise NetworkFileError(f"IK network file {path}: leg {name} was trained for "
                                   f"{'; '.join(diff)}; {retrain}")


def save(nets: dict[str, IKNetwork], path: str | Path, meta: dict[str, Any] | None = None) -> None:
    doc = {"format": FORMAT, "version": VERSION, "meta": meta or {},
           "legs": {leg: net.to_dict() for leg, net in nets.items()}}
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(p)


def load(path: str | Path, expect_kinds: dict[str, tuple[str, ...]] | None = None) -> dict[str, IKNetwork]:
    """The networks of a file `save` wrote; with `expect_kinds` (leg -> joint kinds, e.g. from
    `LegKinematics`), every leg must be present with those joints. Raises NetworkFileError."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise NetworkFileError(f"IK network file {p}: not found ({_where_from(p)})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise NetworkFileError(f"IK network file {p}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise NetworkFileError(f"IK network file {p}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise NetworkFileError(f"IK network file {p}: not a {FORMAT} file")
    if doc.get("version") != VERSION:
        raise NetworkFileError(f"IK network file {p}: version {doc.get('version')!r}, "
                               f"this code reads {VERSION}")
    legs = doc.get("legs")
    if not isinstance(legs, dict) or not legs:
        raise NetworkFileError(f"IK network file {p}: 'legs' must be a non-empty object")
    out: dict[str, IKNetwork] = {}
    for leg, d in legs.items():
        try:
            out[leg] = IKNetwork.from_dict(leg, d)
        except ValueError as exc:
            raise NetworkFileError(f"IK network file {p}: {exc}") from None
    if expect_kinds is not None:
        for leg, kinds in expect_kinds.items():
            if leg not in out:
                raise NetworkFileError(f"IK network file {p}: no network for leg {leg}")
            if out[leg].kinds != tuple(kinds):
                raise NetworkFileError(f"IK network file {p}: leg {leg} has joints {out[leg].kinds}, "
                                       f"the config's are {tuple(kinds)}")
    return out


def _where_from(missing: Path) -> str:
    """What to do about a missing file. A copy of the packaged config names the shipped network
    relative to its own folder, which does not have it: say where the shipped one is."""
    shipped = shipped_path()
    if missing.name == SHIPPED and shipped.is_file() and missing.resolve() != shipped.resolve():
        return (f"the network for the packaged Robot 3 is {shipped}: copy it beside the config, "
                "name it in hlc.ik.weights, or run `robot3 ik train`")
    return "run `robot3 ik train`"


# ---- training --------------------------------------------------------------------------------
Kinematics = Callable[[Array], tuple[Array, Array]]  # joint angles (P, N) -> feet (P, 3), J (P, 3, N)


@dataclass(frozen=True)
class TrainResult:
    net: IKNetwork
    iterations: int
    rms_start: float  # rms residual (see `train`) before and after
    rms_end: float


def _scales(table: IKTable) -> tuple[Array, Array, Array, Array]:
    lo, hi = table.box.lo, table.box.hi
    qlo, qhi = table.q.min(axis=0), table.q.max(axis=0)
    qh = np.maximum((qhi - qlo) / 2.0, 1e-3)
    return (lo + hi) / 2.0, (hi - lo) / 2.0, (qlo + qhi) / 2.0, qh


class _Fit:
    """A least-squares problem over the weights: residual rows r_p (P, R) and their derivative
    with respect to the scaled outputs y_p, A_p (P, R, N), so that dr_p/dtheta = A_p dy_p/dtheta.

    Linearised (`kinematics` None): r_p = A_p (y_p - yt_p) with A_p fixed, the table's foot
    Jacobian rows (mm) over the joint rows. True: the foot rows are the foot error itself,
    1e3 (FK(q(y_p)) - p_p) in mm, and A_p's foot rows the Jacobian at the network's own
    output; the joint rows as before. `weights` scale each point's rows (the robust rounds)."""

    def __init__(self, x: Array, yt: Array, foot_rows: Array | None, joint_weight: float,
                 kinematics: Kinematics | None = None, targets: Array | None = None,
                 out_centre: Array | None = None, out_half: Array | None = None,
                 weights: Array | None = None) -> None:
        self.x, self.yt, self.foot_rows, self.joint_weight = x, yt, foot_rows, joint_weight
        self.kinematics, self.targets = kinematics, targets
        self.out_centre, self.out_half = out_centre, out_half
        n = yt.shape[1]
        self.joint_rows = joint_weight * np.eye(n) if joint_weight > 0 else np.zeros((0, n))
        self.root_w = None if weights is None else np.sqrt(weights)[:, None]

    def reweighted(self, weights: Array) -> _Fit:
        return _Fit(self.x, self.yt, self.foot_rows, self.joint_weight, self.kinematics, self.targets,
                    self.out_centre, self.out_half, weights)

    def evaluate(self, w_in: Array, w_out: Array, rows: bool) -> tuple[Array, Array | None]:
        s = sig(self.x @ w_in.T)
        y = s @ w_out.T
        dy = y - self.yt
        p = len(y)
        parts_r, parts_a = [], []
        if self.kinematics is not None:
            assert self.targets is not None and self.out_centre is not None and self.out_half is not None
            feet, jac = self.kinematics(self.out_centre + self.out_half * y)
            parts_r.append(1e3 * (feet - self.targets))
            parts_a.append(1e3 * jac * self.out_half[None, None, :])
        elif self.foot_rows is not None:
            parts_r.append(np.einsum("prj,pj->pr", self.foot_rows, dy))
            parts_a.append(self.foot_rows)
        if len(self.joint_rows):
            parts_r.append(dy @ self.joint_rows.T)
            parts_a.append(np.broadcast_to(self.joint_rows, (p, *self.joint_rows.shape)))
        r = np.concatenate(parts_r, axis=1)
        a = np.concatenate(parts_a, axis=1) if rows else None
        if self.root_w is not None:
            r = r * self.root_w
            if a is not None:
                a = a * self.root_w[:, :, None]
        return r, a

    def foot_error_mm(self, w_in: Array, w_out: Array) -> Array:
        """Each point's foot error (mm, unweighted): true or linearised as the problem is."""
        r, _ = self.unweighted().evaluate(w_in, w_out, rows=False)
        return np.asarray(np.linalg.norm(r[:, :3], axis=1), dtype=np.float64)

    def unweighted(self) -> _Fit:
        return self if self.root_w is None else self.reweighted(np.ones(len(self.x)))


def train(table: IKTable, *, neurons_per_joint: int = SEED_NEURONS_PER_JOINT, iterations: int = 300,
          starts: int = 4, start_iterations: int = 30, start_points: int | None = None,
          start_true_iterations: int = 0, polish: int = 1, seed: int = 1, foot_weight: float = 1.0,
          joint_weight: float = 1.0, max_points: int | None = None, robust_rounds: int = 6,
          robust_iterations: int = 60, robust_floor_mm: float = 0.2, median_rounds: int = 0,
          kinematics: Kinematics | None = None, true_iterations: int = 60,
          progress: Callable[[int, int | None], None] | None = None) -> TrainResult:
    """Fit Eq. (55) to a table (see the module doc); deterministic for a given `seed`.

    Scouting: `starts` random initial weights, each given `start_iterations` on the linearised
    foot error and (with `kinematics`) `start_true_iterations` on the true one, over a seeded
    random subset of `start_points` training points (default: all); the `polish` cheapest go on.
    The fit has many local minima and where a start ends is a poor guide to where its polish
    ends (measured, front leg, 24 starts: the cheapest start polished to 0.52 mm median, the
    second to 0.49, the third 0.54), so more than one is polished and the one whose median foot
    error over the training points is least is kept.

    Polish: least squares on the linearised foot error first (the table's Jacobians: cheap,
    and it puts the weights near the table's own postures), `iterations` LM iterations. With
    the leg's `kinematics` (batch forward kinematics and Jacobians, `LegModel.batch`), then
    `true_iterations` on the true foot error FK(q(p)) - p: a redundant leg's network may then
    leave the table's posture along its null space where that is easier to represent, which
    the linearised error cannot judge (second order: 0.1 rad of null-space motion moves the
    foot ~1 mm). Measured (L1, 7.5 mm table, held-out grid, after the robust rounds): median
    0.97 -> 0.57 mm, max 16.7 -> 7.7 mm, the postures as near the minimum strain energy ones
    as before (median 5.0 -> 5.4 deg off, the joint rows of `joint_weight` hold them); the
    rear legs, not redundant: unchanged.

    Then `robust_rounds` of iteratively reweighted least squares: each point's rows weighted
    by 1 / max(its foot error, `robust_floor_mm`), `robust_iterations` LM iterations a round,
    so the fit tends to least absolute foot error rather than least squares. Measured (L1,
    linearised): median 1.30 -> 0.95 mm, max 28.6 -> 15.0 mm, the circle's worst z error
    17.7 -> 8.9 mm; least squares alone sits in a minimum where a few edge points cost the
    rest their accuracy. Then `median_rounds` weighted by 1 / max(error, floor)^1.5 (toward
    least sum of sqrt(error)), which gives the bulk of the workspace more of the weights'
    capacity than its fringe: the median falls and the tail grows (measured, middle leg:
    median 0.55 -> 0.50 mm, p95 2.35 -> 2.71 mm). Reweighting only with at least
    `ROBUST_POINTS_PER_WEIGHT` points per weight: on a sparse table it chases individual
    points and the derivative, hence Eq. (58)'s J*, goes wild between them (measured on a 2 cm
    test table: ||J J* - I|| 13.7)."""
    if len(table.p) < 8:
        raise ValueError(f"{table.leg}: table has {len(table.p)} points, too few to train on")
    if foot_weight <= 0 and joint_weight <= 0:
        raise ValueError("foot_weight and joint_weight cannot both be 0")
    if starts < 1 or polish < 1:
        raise ValueError("starts and polish must be at least 1")
    rng = np.random.default_rng(seed)
    c_in, h_in, c_out, h_out = _scales(table)
    idx = np.arange(len(table.p))
    if max_points is not None and len(idx) > max_points:
        idx = np.sort(rng.choice(idx, max_points, replace=False))
    n = table.n
    h = neurons_per_joint * n
    true_weight = joint_weight / foot_weight if foot_weight > 0 else 0.0

    def problems(ix: npt.NDArray[np.intp]) -> tuple[_Fit, _Fit | None]:
        x = np.hstack([(table.p[ix] - c_in) / h_in, np.ones((len(ix), 1))])  # (P, 4)
        yt = (table.q[ix] - c_out) / h_out  # (P, N)
        rows = foot_weight * 1e3 * table.jac[ix] * h_out[None, None, :] if foot_weight > 0 else None
        true = (_Fit(x, yt, None, true_weight, kinematics, table.p[ix], c_out, h_out)
                if kinematics is not None and foot_weight > 0 else None)
        return _Fit(x, yt, rows, joint_weight), true

    fit, true_fit = problems(idx)
    scout_idx = idx
    if start_points is not None and len(idx) > start_points:
        scout_idx = np.sort(rng.choice(idx, start_points, replace=False))
    scout, scout_true = problems(scout_idx)
    robust = foot_weight > 0 and len(idx) >= ROBUST_POINTS_PER_WEIGHT * h * (4 + n)
    polish = min(polish, starts)
    scout_true_its = start_true_iterations if scout_true is not None else 0
    total = (starts * (start_iterations + scout_true_its)
             + polish * (iterations + (true_iterations if true_fit else 0)
                         + ((robust_rounds + median_rounds) * robust_iterations if robust else 0)))
    count = [0]

    def tick() -> None:
        count[0] += 1
        if progress is not None:
            progress(count[0], total)

    scouted: list[tuple[float, Array, Array]] = []
    for _ in range(starts):
        w_in = np.hstack([rng.normal(0.0, 1.5, (h, 3)), rng.normal(0.0, 0.5, (h, 1))])
        w_out = _best_output(scout.x, scout.yt, scout.evaluate(w_in, np.zeros((n, h)), rows=True)[1], w_in)
        w_in, w_out, cost = _lm(scout, w_in, w_out, start_iterations, tick)
        if scout_true is not None and scout_true_its:
            w_in, w_out, cost = _lm(scout_true, w_in, w_out, scout_true_its, tick)
        scouted.append((cost, w_in, w_out))
    scouted.sort(key=lambda s: s[0])
    final = true_fit if true_fit is not None else fit
    cost0 = float(np.sum(fit.evaluate(scouted[0][1], scouted[0][2], rows=False)[0] ** 2))
    best: tuple[float, Array, Array] | None = None
    for _, w_in, w_out in scouted[:polish]:
        w_in, w_out, _ = _lm(fit, w_in, w_out, iterations, tick)
        if true_fit is not None:
            w_in, w_out, _ = _lm(true_fit, w_in, w_out, true_iterations, tick)
        if robust:
            for k in range(robust_rounds + median_rounds):
                power = 1.0 if k < robust_rounds else 1.5
                w = 1.0 / np.maximum(final.foot_error_mm(w_in, w_out), robust_floor_mm) ** power
                w_in, w_out, _ = _lm(final.reweighted(w / w.mean()), w_in, w_out, robust_iterations, tick)
        score = float(np.median(final.foot_error_mm(w_in, w_out)))
        if best is None or score < best[0]:
            best = (score, w_in, w_out)
    assert best is not None
    _, w_in, w_out = best
    r, _ = final.evaluate(w_in, w_out, rows=False)
    cost = float(np.sum(r * r))
    net = IKNetwork(table.leg, table.kinds, w_in, w_out, c_in, h_in, c_out, h_out,
                    (tuple(table.lower.tolist()), tuple(table.upper.tolist())))
    rr = len(idx) * (3 * (foot_weight > 0) + n * (joint_weight > 0))
    return TrainResult(net, total, math.sqrt(cost0 / rr), math.sqrt(cost / rr))


def _best_output(x: Array, yt: Array, a: Array | None, w_in: Array) -> Array:
    """W_O minimising the linearised residual for fixed W_I (linear least squares)."""
    assert a is not None
    s = sig(x @ w_in.T)  # (P, H)
    n, h = yt.shape[1], s.shape[1]
    # r_p = A_p (W_O s_p - yt_p): linear in vec(W_O) (row-major: index j*H + h)
    m = np.einsum("prj,ph->prjh", a, s).reshape(-1, n * h)
    rhs = np.einsum("prj,pj->pr", a, yt).reshape(-1)
    sol = np.linalg.lstsq(m, rhs, rcond=None)[0]
    return np.asarray(sol.reshape(n, h), dtype=np.float64)


def _lm(fit: _Fit, w_in: Array, w_out: Array, iterations: int, tick: Callable[[], None],
        chunk: int = 4096) -> tuple[Array, Array, float]:
    x = fit.x
    h, n = w_in.shape[0], w_out.shape[0]
    n_in = h * 4
    n_theta = n_in + n * h
    r, a = fit.evaluate(w_in, w_out, rows=True)
    assert a is not None
    cost = float(np.sum(r * r))
    mu = 1e-3
    rel = 1.0
    for _ in range(iterations):
        tick()
        jtj = np.zeros((n_theta, n_theta))
        jtr = np.zeros(n_theta)
        for lo in range(0, len(x), chunk):
            xc, ac = x[lo:lo + chunk], a[lo:lo + chunk]
            s = sig(xc @ w_in.T)
            ds = s * (1.0 - s)
            # dy_j/dW_I[h,k] = W_O[j,h] ds_h x_k ; dy_j/dW_O[j',h] = delta_jj' s_h
            g_in = np.einsum("jh,ph,pk->pjhk", w_out, ds, xc).reshape(len(xc), n, n_in)
            g_out = np.einsum("jl,ph->pjlh", np.eye(n), s).reshape(len(xc), n, n * h)
            g = np.concatenate([g_in, g_out], axis=2)  # (P, N, theta)
            jr = np.einsum("prj,pjt->prt", ac, g).reshape(-1, n_theta)
            jtj += jr.T @ jr
            jtr += jr.T @ r[lo:lo + chunk].reshape(-1)
        diag = np.diag(jtj).copy()
        improved = False
        for _ in range(12):
            try:
                step = np.linalg.solve(jtj + mu * np.diag(diag + 1e-12 * (1.0 + diag.max())), -jtr)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            wi = w_in + step[:n_in].reshape(h, 4)
            wo = w_out + step[n_in:].reshape(n, h)
            r_new, _ = fit.evaluate(wi, wo, rows=False)
            c_new = float(np.sum(r_new * r_new))
            if c_new < cost:
                w_in, w_out, improved = wi, wo, True
                r, a = fit.evaluate(w_in, w_out, rows=True)
                assert a is not None
                rel = (cost - c_new) / cost
                cost = c_new
                mu = max(mu / 3.0, 1e-12)
                break
            mu *= 4.0
        if not improved or rel < 1e-10:
            break
    return w_in, w_out, cost
