"""`robot3 calibrate valves`: measure each valve's curve and write the LLC's 48 tables;
`robot3 calibrate joints`: measure each joint's apparent pneumatic damping in air.

On the simulator (the `sim` plant, the default; `--set sim.valve_variability=0.4` for valves up
to the seed's "40 % off"): the valve stand of `sim_backend/valve_stand.py` holds every joint
still and measures each valve's steady force over duties 0..100 %, writes the tables to
`--out` (the format of `llc.control.valve_curve.ValveCurves`), says how far each valve is from
the seed's Eq. (20), and checks what the tables buy: the worst steady torque error of any
joint over target forces 0.3..0.8 F_max, with Eq. (21) alone and with the tables, each duty
driven through the LLC's scheduler with its duty dithering on (`llc.duty_dither`), and the
tables once more with plain whole-percent rounding (the 1 % resolution's floor). `--plot`
draws every valve's measured curve beside Eq. (20).

On hardware, `--hal NAME --joint J` (`llc.load_cell_stand`): joint J fixed in a fixture with a
load cell in line with its cylinder, wired to `calibration.load_cell_channel`; both of its
valves swept through the HAL on the real-time clock, the two tables merged into `--out` (the
file's other valves kept, so a robot is calibrated joint by joint), a progress bar, and how far
each is from Eq. (20). It energizes valves: it asks for "yes" first unless `--yes`.

`robot3 calibrate joints` (the simulator only): the robot suspended, every joint's set-point a
triangle wave under the `[hlc.airwalk]` stiffness and the `[hlc.joints]` damping and
coactivation; each joint's apparent pneumatic damping B_p (`sim_backend.joint_damping`), printed
as the `hlc.airwalk.pneumatic_damping_n_m_s` line to put in the config, and with `--out` written
as JSON. On hardware the same experiment needs the robot hung in the air and set-points through
the LLC daemon: not built (only the simulator's is).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from config import Robot3Config
from tools.common import config_from, report
from tools.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("what", choices=["valves", "joints"],
                        help="valves: per-valve curves; joints: each joint's pneumatic damping in air")
    parser.add_argument("--out", metavar="PATH", default=None,
                        help="the file to write (JSON): valve curves (required) or the joints' damping")
    parser.add_argument("--plot", metavar="PNG", default=None, help="also plot every valve beside Eq. (20)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--hal", metavar="NAME", default=None,
                        help="calibrate on hardware through this HAL backend, with a load cell "
                        "(needs --joint)")
    parser.add_argument("--joint", metavar="NAME", default=None, help="--hal: the joint in the fixture")
    parser.add_argument("--duty-step", type=int, default=5, metavar="PCT",
                        help="--hal: duty grid step, percent (default 5: 0, 5, ..., 100)")
    parser.add_argument("--yes", action="store_true", help="--hal: do not ask before energizing valves")


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    if args.what == "joints":
        return _run_joints(cfg, args)
    if args.out is None:
        raise UsageError("calibrate valves needs --out PATH (the valve-curve file to write)")
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {out}: is a directory")
    hal = args.hal if args.hal is not None else cfg.llc.hal
    if hal != "sim":  # hardware (or any other backend): a load cell on one joint
        args.hal = hal
        return _run_load_cell(cfg, args, out)
    if args.joint is not None:
        raise UsageError("--joint is for --hal NAME (a load cell on one joint); the simulator's stand "
                         "measures all 48 valves at once")
    from sim_backend.calibration import calibrate
    from tools.progress import ProgressBar

    bar = ProgressBar("calibrate valves", unit="runs")
    try:
        result = calibrate(cfg, progress=bar)
    finally:
        bar.close()
    result.curves.save(out)
    summary: dict[str, Any] = {"out": str(out), "valve_variability": cfg.sim.valve_variability,
                               **result.summary()}
    if args.plot:
        summary["plot"] = _plot(result.grid, result.measured,
                                "Valve curves on the simulator's valve stand (joint held still, simple PWM)",
                                Path(args.plot))
    report(summary, args.json, _print)
    return 0


def _print(s: dict[str, Any]) -> None:
    rows = sorted(s["per_valve"], key=lambda r: -r["distance_from_eq20"])
    lines = [
        f"robot3 calibrate valves: 48 tables written to {s['out']} (valve_variability "
        f"{s['valve_variability']})",
        f"  worst steady torque error over F/F_max {s['targets'][0]}..{s['targets'][-1]}: "
        f"Eq. (21) alone {s['max_torque_error_pct_eq21']:.1f} %, calibrated "
        f"{s['max_torque_error_pct_calibrated']:.2f} % (LLC duty dithering on; without it "
        f"{s['max_torque_error_pct_calibrated_no_dither']:.2f} %, whole-percent floor "
        f"{s['max_torque_error_pct_resolution_limit']:.2f} %)",
        "  farthest from Eq. (20) (max |F - Eq.20| over the duty grid):",
        *(f"    valve {r['valve']:2d}: {r['distance_from_eq20']:.3f}   error Eq. (21) "
          f"{r['error_pct_eq21']:6.1f} %, calibrated {r['error_pct_calibrated']:4.1f} %" for r in rows[:6]),
    ]
    if "plot" in s:
        lines.append(f"  plot: {s['plot']}")
    lines.append(f"  use them: llc.valve_curves = \"{s['out']}\" in the config (or --set "
                 f"llc.valve_curves={s['out']}); with llc.duty_dither = true for the dithered figure")
    print("\n".join(lines))


def _plot(grid: Sequence[float], measured: Sequence[Sequence[float]], title: str, path: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from llc.control.valve_curve import eq20

    fig, ax = plt.subplots(figsize=(9, 5.5))
    grid = list(grid)
    for k, forces in enumerate(measured):
        ax.plot(grid, forces, color="tab:blue", alpha=0.35, linewidth=0.8,
                label="measured, one line per valve" if k == 0 else None)
    ax.plot(grid, [max(0.0, eq20(d)) for d in grid], color="black", linewidth=2.0,
            label="seed Eq. (20)")
    ax.set_xlabel("commanded duty cycle (%)")
    ax.set_ylabel("steady force F / F_max")
    ax.set_title(title)
    ax.set_xlim(0, 100)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _run_load_cell(cfg: Robot3Config, args: argparse.Namespace, out: Path) -> int:
    from hal.registry import create_hal
    from llc.control.valve_curve import ValveCurves, eq20
    from llc.load_cell_stand import LoadCellStand
    from llc.rtclock import RealTimeClock
    from tools.progress import ProgressBar

    if args.joint is None:
        raise UsageError("--hal NAME needs --joint NAME: the joint in the fixture with the load cell")
    if not 1 <= args.duty_step <= 50:
        raise UsageError("--duty-step must be 1..50 %")
    names = [j.name for j in cfg.robot.joints]
    if args.joint not in names:
        raise UsageError(f"--joint {args.joint!r}: no such joint (one of {', '.join(names)})")
    if not args.yes:
        if not sys.stdin.isatty():
            raise UsageError("this energizes valves: give --yes when not at a terminal")
        answer = input(f"joint {args.joint} fixed, load cell on channel {cfg.calibration.load_cell_channel}; "
                       "energize its valves? type yes: ")
        if answer.strip().lower() != "yes":
            print("not calibrated", file=sys.stderr)
            return 1
    curves = ValveCurves.load(out, cfg.robot.valves) if out.exists() else ValveCurves(cfg.robot.valves)
    duties = [float(d) for d in range(0, 101, args.duty_step)]
    if duties[-1] != 100.0:
        duties.append(100.0)
    hal = create_hal(args.hal, cfg)
    clock = RealTimeClock(cfg.llc.tick_hz, cfg.realtime.spin_s)
    bar = ProgressBar("calibrate valves", unit="duties")
    try:
        hal.open(clock)
        clock.start()
        stand = LoadCellStand(cfg, hal, clock)
        got = stand.measure(args.joint, duties, progress=bar)
    finally:
        bar.close()
        hal.close()
    for valve, forces in ((got.extensor_valve, got.extensor), (got.flexor_valve, got.flexor)):
        mono, best = [], 0.0
        for f in forces:  # non-decreasing, as the LLC's tables must be (noise on a flat run)
            best = max(best, f)
            mono.append(best)
        curves.set_table(valve, duties, mono)
    curves.save(out)
    summary: dict[str, Any] = {
        "out": str(out), "hal": args.hal, "joint": args.joint, "duties": duties,
        "valves": {side: {"valve": v, "force": [round(f, 4) for f in forces],
                          "distance_from_eq20": round(max(abs(f - eq20(d)) for d, f in zip(duties, forces,
                                                                                           strict=True)), 4)}
                   for side, v, forces in (("extensor", got.extensor_valve, got.extensor),
                                           ("flexor", got.flexor_valve, got.flexor))},
    }
    if args.plot:
        summary["plot"] = _plot(duties, [got.extensor, got.flexor],
                                f"Valve curves of {args.joint} through HAL {args.hal} (load cell)",
                                Path(args.plot))
    report(summary, args.json, _print_load_cell)
    return 0


def _print_load_cell(s: dict[str, Any]) -> None:
    lines = [f"robot3 calibrate valves: joint {s['joint']} through HAL {s['hal']}: 2 tables merged "
             f"into {s['out']}"]
    for side, v in s["valves"].items():
        lines.append(f"  {side} valve {v['valve']:2d}: max |F - Eq.20| {v['distance_from_eq20']:.3f}; "
                     f"F/F_max at 50 % {v['force'][len(v['force']) // 2]:.3f}")
    print("\n".join(lines))


def _run_joints(cfg: Robot3Config, args: argparse.Namespace) -> int:
    import json

    from sim_backend.joint_damping import DampingSetup, measure_joint_damping

    if (args.hal or cfg.llc.hal) != "sim":
        raise UsageError("calibrate joints runs on the simulator only (on hardware it needs the robot "
                         "hung in the air and set-points through the LLC daemon: not built)")
    setup = DampingSetup(stiffness=cfg.hlc.airwalk.stiffness_n_m_rad, damping=cfg.hlc.joints.damping_n_m_s,
                         coactivation=cfg.hlc.joints.coactivation_pct)
    found = measure_joint_damping(cfg, setup)
    values = ", ".join(f"{j.damping_n_m_s:.2f}" for j in found)
    summary: dict[str, Any] = {
        "setup": {"stiffness_n_m_rad": setup.stiffness, "damping_n_m_s": setup.damping,
                  "coactivation_pct": setup.coactivation, "ramp_s": setup.ramp_s,
                  "amplitude": setup.amplitude},
        "joints": [j.as_json() for j in found],
        "config": f"pneumatic_damping_n_m_s = [{values}]",
    }
    if args.out is not None:
        out = Path(args.out)
        if out.is_dir():
            raise UsageError(f"--out {out}: is a directory")
        out.write_text(json.dumps(summary, indent=1) + "\n")
        summary["out"] = str(out)
    report(summary, args.json, _print_joints)
    return 0


def _print_joints(s: dict[str, Any]) -> None:
    st = s["setup"]
    lines = [f"robot3 calibrate joints: apparent pneumatic damping in air (K {st['stiffness_n_m_rad']:g}, "
             f"B {st['damping_n_m_s']:g}, coactivation {st['coactivation_pct']:g} %)"]
    lines += [f"  {j['joint']:<12} B_p {j['damping_n_m_s']:6.2f} N m s/rad   (kept up with "
              f"{100 * j['tracking']:3.0f} % of a {j['ramp_rad_s']:.2f} rad/s ramp)" for j in s["joints"]]
    lines.append("  for [hlc.airwalk] in the config:")
    lines.append(f"  {s['config']}")
    if "out" in s:
        lines.append(f"  written to {s['out']}")
    print("\n".join(lines))
