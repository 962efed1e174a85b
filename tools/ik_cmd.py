"""`robot3 ik train|eval`: the inverse kinematics network of seed section 5.7.

- `train [--out PATH] [--spacing-mm N] [--neurons-per-joint K] [--iterations N] [--starts N]
  [--polish N] [--jobs N]`: builds each leg's minimum strain energy table over its walking workspace
  (`hlc.ik.tables`: standing foot +- 5.5 x 5.5 x 2.75 in, default 7.5 mm grid; cached in the
  user's cache folder, see `cache_dir`), trains Eq. (55) on it (`hlc.ik.network`,
  Levenberg-Marquardt, seeded: `--starts` random starts scouted, the `--polish` cheapest
  trained fully, the least median foot error kept; `--jobs` legs side by side in worker
  processes, `hlc.ik.train_jobs`) with a progress bar on stderr, and writes the weights, each
  leg stamped with the leg model it was trained for (`network.stamped`), to `--out` (default:
  `default_out`: the config's `hlc.ik.weights`, except that the network shipped in the package
  folder is never overwritten without `--out`: then `ik_weights.json` in the current
  directory). Right legs whose joint range mirrors their left partner's get the mirrored left
  network (identical by symmetry).
- `eval [--weights PATH] [--json]`: the network of `--weights` (default `hlc.ik.weights`: the
  shipped network with the packaged config), refused when trained for other legs than the
  config's (`network.check_trained_for`), against the exact kinematics:
  `median_error_mm`, `max_error_mm`: |FK(net(x)) - x| over a held-out grid (spacing twice the
  training one, offset a quarter of it... see `HELD_OUT`) of reachable in-range points, all legs;
  `circle_max_z_error_mm` (worst |z error| on the seed's Figure 20 circle: 5 in radius, in the
  x-y plane 6 in below the shoulder, centred on the standing foot, worst over the legs), with
  the signed +/- z errors per leg, the Figure 21 7 x 7 in square likewise, and
  `jjstar_minus_i_median` / `_max`: the spectral norm of J(net(x)) J*(x) - I (Eq. 58) over
  the held-out grid; `posture_deviation_deg_median` / `_p95`: the largest joint's difference
  from the minimum strain energy posture (what the training's joint weight trades for foot
  accuracy on a redundant leg). The held-out tables are cached like the training ones.

Table cache: `$XDG_CACHE_HOME/robot3/ik/` (default `~/.cache/robot3/ik/`), one .npz per kind,
spacing and leg set, named by a digest of the legs' models and workspaces, so configs do not
overwrite each other's tables; never next to the weights (the package folder may be read-only
and the tables are megabytes), none with `--no-cache` or when the folder cannot be written.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from config import Robot3Config
from tools.common import config_from, emit_json
from tools.errors import UsageError

DEFAULT_WEIGHTS = "ik_weights.json"
DEFAULT_JOINT_WEIGHT = 1.0
DEFAULT_STARTS = 64
DEFAULT_POLISH = 6
DEFAULT_JOBS = max(1, min(os.cpu_count() or 1, 3))  # three legs of their own (the right mirror the left)
SCOUT_POINTS = 2000  # each start is scouted on this many table points (`network.train`)
SCOUT_ITERATIONS = (60, 40)  # LM iterations of a start: linearised, then true foot error
MEDIAN_ROUNDS = 4
HELD_OUT_SPACING_FACTOR = 2.0  # held-out grid spacing / training spacing
HELD_OUT_OFFSET = 0.25  # of the held-out spacing = half a training spacing: no shared points
PATH_POINTS = 360
PATH_Z_M = -6 * 0.0254  # Figures 20-21: 6 inches below the body-coxa joint
CIRCLE_RADIUS_M = 5 * 0.0254
SQUARE_SIDE_M = 7 * 0.0254


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    tr = sub.add_parser("train", help="build the tables and train the network")
    tr.add_argument("--out", metavar="PATH", default=None,
                    help="weights file (default: hlc.ik.weights when your config or --set names one; "
                         f"./{DEFAULT_WEIGHTS} when it is the network shipped in the package folder, "
                         "which only an explicit --out overwrites)")
    tr.add_argument("--spacing-mm", type=float, default=7.5, metavar="N",
                    help="training grid spacing (default 7.5 mm; the seed's was 2 in = 50.8 mm)")
    tr.add_argument("--neurons-per-joint", type=int, default=3, metavar="K",
                    help="hidden sigmoids per joint (default 3, the seed's form)")
    tr.add_argument("--iterations", type=int, default=200, metavar="N",
                    help="Levenberg-Marquardt iterations of the final polish (default 200)")
    tr.add_argument("--seed", type=int, default=1, help="random seed of the starts (default 1)")
    tr.add_argument("--starts", type=int, default=DEFAULT_STARTS, metavar="N",
                    help=f"random initial weights scouted per leg (default {DEFAULT_STARTS})")
    tr.add_argument("--polish", type=int, default=DEFAULT_POLISH, metavar="N",
                    help="the cheapest scouted starts trained fully, the best kept "
                         f"(default {DEFAULT_POLISH})")
    tr.add_argument("--jobs", type=int, default=DEFAULT_JOBS, metavar="N",
                    help=f"legs trained side by side, one process each (default {DEFAULT_JOBS}: this "
                         "machine's CPUs, at most the three legs of their own; the weights are the "
                         "same for any N)")
    tr.add_argument("--joint-weight", type=float, default=DEFAULT_JOINT_WEIGHT, metavar="W",
                    help="weight of the scaled joint error beside the foot error in mm (default "
                         f"{DEFAULT_JOINT_WEIGHT}: how closely a redundant leg keeps the minimum "
                         "strain energy posture)")
    tr.add_argument("--max-points", type=int, default=4000, metavar="N",
                    help="train on a seeded random subset of this many table points per leg (default 4000)")
    tr.add_argument("--legs", default=None, metavar="L1,L2,...", help="only these legs (default all)")
    tr.add_argument("--no-cache", action="store_true", help="do not read or write the table cache")
    tr.add_argument("--json", action="store_true", help="print one JSON object")
    ev = sub.add_parser("eval", help="foot errors of the trained network")
    ev.add_argument("--weights", metavar="PATH", default=None, help="weights file (default: hlc.ik.weights)")
    ev.add_argument("--spacing-mm", type=float, default=None, metavar="N",
                    help="held-out grid spacing (default: twice the training spacing in the file)")
    ev.add_argument("--no-cache", action="store_true", help="do not read or write the held-out table cache")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    for p in (tr, ev):
        p.add_argument("--config", metavar="PATH", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        p.add_argument("--set", metavar="KEY=VALUE", action="append", default=argparse.SUPPRESS,
                       dest="overrides", help=argparse.SUPPRESS)
        p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                       help=argparse.SUPPRESS)


def _legs(cfg: Robot3Config, only: str | None) -> dict[str, Any]:
    from hlc.ik.strain_energy import leg_models

    legs = leg_models(cfg.robot)
    if only:
        names = [s.strip() for s in only.split(",") if s.strip()]
        bad = [n for n in names if n not in legs]
        if bad:
            raise UsageError(f"--legs: no leg {', '.join(bad)} in the config (have {', '.join(legs)})")
        legs = {n: legs[n] for n in names}
    return legs


def default_out(cfg: Robot3Config) -> Path:
    """Where `train` writes without `--out`: the config's `hlc.ik.weights`, unless that is the
    network shipped in the package folder (the packaged config's default): overwriting it would
    change the installed package's network behind the user's back, so then ./ik_weights.json."""
    from hlc.ik.network import shipped_path

    weights = cfg.hlc.ik.weights
    if not weights or Path(weights).resolve() == shipped_path().resolve():
        return Path(DEFAULT_WEIGHTS)
    return Path(weights)


def cache_dir() -> Path | None:
    """The tables' cache folder, `$XDG_CACHE_HOME/robot3/ik` (default `~/.cache/robot3/ik`);
    None (no cache) when it cannot be made or written: the tables are only a speed-up."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    try:
        root = Path(base) if Path(base).is_absolute() else Path.home() / ".cache"  # XDG: ignore relative
    except (RuntimeError, KeyError):  # no home directory
        return None
    folder = root / "robot3" / "ik"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return folder if os.access(folder, os.W_OK) else None


def table_cache(legs: dict[str, Any], kind: str, spacing_mm: float, offset: float) -> Path | None:
    """The cache file of `legs`' tables (`kind` "train" or "heldout"): named by a digest of what
    the tables depend on (each leg's model and workspace box, the grid), so another config's or
    workspace's tables get another file rather than overwriting these."""
    from hlc.ik import network, tables

    folder = cache_dir()
    if folder is None:
        return None
    key = {"spacing_mm": spacing_mm, "offset": offset, "legs": {
        name: {"kinds": list(leg.kinds), "lower_rad": leg.lower.tolist(), "upper_rad": leg.upper.tolist(),
               "record": {k: list(v) for k, v in network.leg_record(leg).items()},
               "box": [list(tables.walking_box(leg).centre), list(tables.walking_box(leg).half)]}
        for name, leg in legs.items()}}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return folder / f"{kind}-{spacing_mm:g}mm-{','.join(legs)}-{digest}.npz"


def mirror_partner(legs: dict[str, Any], name: str) -> str | None:
    """The left leg whose network a right leg can reuse: same joints and range, and the
    mirrored foot positions at a few joint configurations."""
    if not name.startswith("R"):
        return None
    other = "L" + name[1:]
    if other not in legs:
        return None
    a, b = legs[name], legs[other]
    if a.kinds != b.kinds or not (np.array_equal(a.lower, b.lower) and np.array_equal(a.upper, b.upper)):
        return None
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = a.lower + (a.upper - a.lower) * rng.random(a.n)
        pa, pb = a.fk(q), b.fk(q)
        if not np.allclose(pa, pb * np.array([1.0, -1.0, 1.0]), atol=1e-12):
            return None
    return other


def train_all(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from hlc.ik import network, tables
    from hlc.ik.train_jobs import TrainJob, train_in_parallel
    from tools.progress import ProgressBar

    if not 2.0 <= args.spacing_mm <= 60.0:
        raise UsageError("--spacing-mm must be 2..60")
    if not 1 <= args.neurons_per_joint <= 50:
        raise UsageError("--neurons-per-joint must be 1..50")
    if not 1 <= args.iterations <= 100_000:
        raise UsageError("--iterations must be 1..100000")
    if not 0.0 < args.joint_weight <= 100.0:
        raise UsageError("--joint-weight must be in (0, 100]")
    if not 1 <= args.starts <= 1000:
        raise UsageError("--starts must be 1..1000")
    if not 1 <= args.polish <= args.starts:
        raise UsageError(f"--polish must be 1..--starts ({args.starts})")
    if not 1 <= args.jobs <= 64:
        raise UsageError("--jobs must be 1..64")
    out = Path(args.out) if args.out else default_out(cfg)
    spacing = args.spacing_mm / 1e3
    legs = _legs(cfg, args.legs)
    start = time.perf_counter()
    own = {n: leg for n, leg in legs.items() if mirror_partner(legs, n) is None}
    cache = None if args.no_cache else table_cache(own, "train", args.spacing_mm, 0.0)
    bars: list[ProgressBar] = []

    def bar_for(label: str, unit: str) -> Any:
        bar = ProgressBar(label, unit=unit)
        bars.append(bar)
        return bar.update

    t0 = time.perf_counter()
    try:
        tabs = tables.tables_for(own, spacing, cache=cache,
                                 progress=lambda n: bar_for(f"table {n}", "points"))
    finally:
        for b in bars:
            b.close()
    table_s = time.perf_counter() - t0
    nets: dict[str, network.IKNetwork] = {}
    per_leg: dict[str, Any] = {}
    t1 = time.perf_counter()
    jobs = [TrainJob(table=tab, leg=own[name], neurons_per_joint=args.neurons_per_joint,
                     iterations=args.iterations, starts=args.starts, start_points=SCOUT_POINTS,
                     start_iterations=SCOUT_ITERATIONS[0], start_true_iterations=SCOUT_ITERATIONS[1],
                     polish=args.polish, median_rounds=MEDIAN_ROUNDS, seed=args.seed,
                     max_points=args.max_points, joint_weight=args.joint_weight)
            for name, tab in tabs.items()]
    workers = min(args.jobs, len(jobs))
    bar = ProgressBar(f"train {','.join(tabs)} ({workers} at a time)", unit="LM steps")
    try:
        results = train_in_parallel(jobs, workers, bar.update)
    finally:
        bar.close()
    for name, tab in tabs.items():
        res = results[name]
        nets[name] = res.net
        per_leg[name] = {**tab.summary(), "rms_residual_start": res.rms_start,
                         "rms_residual_end": res.rms_end}
    for name in legs:
        partner = mirror_partner(legs, name)
        if partner is not None:
            nets[name] = nets[partner].mirrored(name)
            per_leg[name] = {"mirrored_from": partner}
    train_s = time.perf_counter() - t1
    # each leg's record of the leg model it was trained for, refused where used if stale
    ordered = {n: network.stamped(nets[n], legs[n]) for n in legs}
    meta = {"spacing_m": spacing, "neurons_per_joint": args.neurons_per_joint, "iterations": args.iterations,
            "seed": args.seed, "joint_weight": args.joint_weight, "starts": args.starts,
            "polish": args.polish, "median_rounds": MEDIAN_ROUNDS,
            "form": "seed Eq. (55): q = c + h * W_O sig(W_I [s; 1]), s = (p - c_in) / h_in"}
    network.save(ordered, out, meta)
    return {"out": str(out), "legs": per_leg, "table_s": round(table_s, 2), "train_s": round(train_s, 2),
            "wall_s": round(time.perf_counter() - start, 2), "neurons_per_joint": args.neurons_per_joint,
            "spacing_mm": args.spacing_mm, "tables_cache": None if cache is None else str(cache)}


def _path_errors(leg: Any, net: Any, pts: np.ndarray) -> dict[str, float]:
    from hlc.ik.tables import in_range_along

    q = net.forward(pts)
    feet = np.array([leg.fk(qq) for qq in q])
    e = (feet - pts) * 1e3
    ez = e[:, 2]
    inside = in_range_along(leg, pts)
    ez_in = ez[inside]
    return {"in_range_fraction": float(inside.mean()),
            "max_z_error_in_range_mm": float(np.max(np.abs(ez_in))) if len(ez_in) else math.nan,
            "max_z_error_mm": float(np.max(np.abs(ez))), "z_error_plus_mm": float(max(0.0, ez.max())),
            "z_error_minus_mm": float(min(0.0, ez.min())),
            "max_error_mm": float(np.max(np.linalg.norm(e, axis=1)))}


def circle_path(centre_xy: np.ndarray, n: int = PATH_POINTS) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.stack([centre_xy[0] + CIRCLE_RADIUS_M * np.cos(t), centre_xy[1] + CIRCLE_RADIUS_M * np.sin(t),
                     np.full(n, PATH_Z_M)], axis=1)


def square_path(centre_xy: np.ndarray, n: int = PATH_POINTS) -> np.ndarray:
    a = SQUARE_SIDE_M / 2
    corners = np.array([[a, a], [-a, a], [-a, -a], [a, -a], [a, a]])
    per = n // 4
    seg = [corners[i] + np.outer(np.linspace(0, 1, per, endpoint=False), corners[i + 1] - corners[i])
           for i in range(4)]
    xy = np.vstack(seg) + centre_xy
    return np.hstack([xy, np.full((len(xy), 1), PATH_Z_M)])


def evaluate(cfg: Robot3Config, nets: dict[str, Any], spacing_m: float, *, legs_only: list[str] | None = None,
             table_cache: Path | None = None) -> dict[str, Any]:
    """The figures of the module doc for the networks `nets` (held-out grid at `spacing_m`)."""
    from hlc.ik import tables
    from hlc.ik.strain_energy import leg_models

    legs = leg_models(cfg.robot)
    names = [n for n in (legs_only or list(legs)) if n in nets]
    if not names:
        raise UsageError("the network file has none of the config's legs")
    held = tables.tables_for({n: legs[n] for n in names}, spacing_m, HELD_OUT_OFFSET, cache=table_cache)
    errs, norms, devs, per_leg = [], [], [], {}
    circle_worst, square_worst, circle_in = 0.0, 0.0, 0.0
    for n in names:
        leg, net, tab = legs[n], nets[n], held[n]
        q = net.forward(tab.p)
        feet = np.array([leg.fk(qq) for qq in q]).reshape(-1, 3)
        e = np.linalg.norm(feet - tab.p, axis=1) * 1e3
        dev = np.degrees(np.max(np.abs(q - tab.q), axis=1))  # from the minimum strain energy posture
        js = net.pinv(tab.p)
        jj = np.array([leg.jacobian(qq) @ j for qq, j in zip(q, js, strict=True)]).reshape(-1, 3, 3)
        nm = np.linalg.norm(jj - np.eye(3), ord=2, axis=(1, 2))
        centre = tables.standing_foot(leg)[:2]
        circ = _path_errors(leg, net, circle_path(centre))
        sq = _path_errors(leg, net, square_path(centre))
        circle_worst = max(circle_worst, circ["max_z_error_mm"])
        if np.isfinite(circ["max_z_error_in_range_mm"]):
            circle_in = max(circle_in, circ["max_z_error_in_range_mm"])
        square_worst = max(square_worst, sq["max_z_error_mm"])
        errs.append(e)
        norms.append(nm)
        devs.append(dev)
        per_leg[n] = {"held_out_points": len(e),
                      "median_error_mm": float(np.median(e)) if len(e) else math.nan,
                      "max_error_mm": float(e.max()) if len(e) else math.nan,
                      "p95_error_mm": float(np.percentile(e, 95)) if len(e) else math.nan,
                      "circle": circ, "square": sq,
                      "jjstar_minus_i_median": float(np.median(nm)) if len(nm) else math.nan,
                      "posture_deviation_deg_median": float(np.median(dev)) if len(dev) else math.nan,
                      "posture_deviation_deg_p95": float(np.percentile(dev, 95)) if len(dev) else math.nan,
                      "out_of_range": tab.out_of_range, "unreachable": tab.unreachable}
    all_e, all_n, all_d = np.concatenate(errs), np.concatenate(norms), np.concatenate(devs)
    return {"median_error_mm": float(np.median(all_e)), "max_error_mm": float(np.max(all_e)),
            "p95_error_mm": float(np.percentile(all_e, 95)),
            "circle_max_z_error_mm": circle_worst, "square_max_z_error_mm": square_worst,
            "circle_max_z_error_in_range_mm": circle_in,
            "jjstar_minus_i_median": float(np.median(all_n)), "jjstar_minus_i_max": float(np.max(all_n)),
            "posture_deviation_deg_median": float(np.median(all_d)),
            "posture_deviation_deg_p95": float(np.percentile(all_d, 95)),
            "held_out_points": len(all_e), "held_out_spacing_mm": spacing_m * 1e3,
            "held_out_offset": HELD_OUT_OFFSET, "legs": per_leg,
            "paths": {"z_m": PATH_Z_M, "circle_radius_m": CIRCLE_RADIUS_M, "square_side_m": SQUARE_SIDE_M,
                      "centre": "each leg's standing foot (x, y)", "points": PATH_POINTS}}


def _eval(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from hlc.ik import network
    from hlc.ik.strain_energy import leg_models

    path = args.weights or cfg.hlc.ik.weights
    if not path:
        raise UsageError("no IK network: hlc.ik.weights is empty and no --weights given "
                         "(train one with `robot3 ik train`)")
    legs = leg_models(cfg.robot)
    try:
        nets = network.load(path)
        network.check_trained_for(path, nets, legs)  # its figures would be another leg's
    except network.NetworkFileError as exc:
        raise UsageError(str(exc)) from None
    spacing_mm = args.spacing_mm
    if spacing_mm is None:
        meta = json.loads(Path(path).read_text()).get("meta", {})
        train_mm = float(meta.get("spacing_m", 0.0075)) * 1e3
        spacing_mm = HELD_OUT_SPACING_FACTOR * train_mm
    if not 2.0 <= spacing_mm <= 100.0:
        raise UsageError("--spacing-mm must be 2..100")
    start = time.perf_counter()
    held = {n: legs[n] for n in legs if n in nets}
    cache = None if args.no_cache or not held else table_cache(held, "heldout", spacing_mm, HELD_OUT_OFFSET)
    out = evaluate(cfg, nets, spacing_mm / 1e3, table_cache=cache)
    out["weights"] = str(path)
    out["tables_cache"] = None if cache is None else str(cache)
    out["wall_s"] = round(time.perf_counter() - start, 2)
    return out


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    if args.action == "train":
        s = train_all(cfg, args)
        if args.json:
            emit_json(s)
        else:
            print(f"wrote {s['out']} (tables {s['table_s']} s, training {s['train_s']} s)")
            # a config file takes a relative path from its own folder: give it the absolute one
            print(f"  use it: hlc.ik.weights = \"{Path(s['out']).absolute()}\" in a config file "
                  f"(or --set hlc.ik.weights={s['out']})")
        return 0
    s = _eval(cfg, args)
    if args.json:
        emit_json(s)
    else:
        print(f"IK network {s['weights']}: held-out foot error median {s['median_error_mm']:.3f} mm, "
              f"max {s['max_error_mm']:.2f} mm over {s['held_out_points']} points")
        print(f"  circle (Fig. 20) worst |z| error {s['circle_max_z_error_mm']:.2f} mm; "
              f"square (Fig. 21) {s['square_max_z_error_mm']:.2f} mm")
        print(f"  |J J* - I| median {s['jjstar_minus_i_median']:.3f}, max {s['jjstar_minus_i_max']:.3f}; "
              f"posture {s['posture_deviation_deg_median']:.1f} deg from minimum strain energy (median)")
        for leg, d in s["legs"].items():
            c = d["circle"]
            print(f"  {leg}: median {d['median_error_mm']:.3f} mm, max {d['max_error_mm']:.2f} mm, "
                  f"circle worst |z| {c['max_z_error_mm']:.2f} mm ({c['max_z_error_in_range_mm']:.2f} "
                  f"where in range, {100 * c['in_range_fraction']:.0f} % of it)")
    sys.stdout.flush()
    return 0
