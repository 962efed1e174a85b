"""`robot3 calibrate valves`: measure each valve's curve and write the LLC's 48 tables.

On the simulator (the `sim` plant, the default; `--set sim.valve_variability=0.4` for valves up
to the seed's "40 % off"): the test stand of `sim_backend/test_stand.py` holds every joint
still and measures each valve's steady force over duties 0..100 %, writes the tables to
`--out` (the format of `llc.control.valve_curve.ValveCurves`), says how far each valve is from
the seed's Eq. (20), and checks what the tables buy: the worst steady torque error of any
joint over target forces 0.3..0.8 F_max, with Eq. (21) alone and with the tables, each duty
driven through the LLC's scheduler with its duty dithering on (`llc.duty_dither`), and the
tables once more with plain whole-percent rounding (the 1 % resolution's floor). `--plot`
draws every valve's measured curve beside Eq. (20). On hardware (a load cell through the HAL)
this arrives with the drivers (issue 8).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from tools.common import config_from, report
from tools.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("what", choices=["valves"], help="what to calibrate")
    parser.add_argument("--out", metavar="PATH", required=True, help="the valve-curve file to write (JSON)")
    parser.add_argument("--plot", metavar="PNG", default=None, help="also plot every valve beside Eq. (20)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    if cfg.llc.hal != "sim":
        raise UsageError(f"calibrate valves: on the simulator only for now (llc.hal = {cfg.llc.hal!r}); "
                         "hardware with a load cell arrives with the drivers (issue 8)")
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {out}: is a directory")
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
        summary["plot"] = _plot(result, Path(args.plot))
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


def _plot(result: Any, path: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from llc.control.valve_curve import eq20

    fig, ax = plt.subplots(figsize=(9, 5.5))
    grid = list(result.grid)
    for k, forces in enumerate(result.measured):
        ax.plot(grid, forces, color="tab:blue", alpha=0.35, linewidth=0.8,
                label="measured, one line per valve" if k == 0 else None)
    ax.plot(grid, [max(0.0, eq20(d)) for d in grid], color="black", linewidth=2.0,
            label="seed Eq. (20)")
    ax.set_xlabel("commanded duty cycle (%)")
    ax.set_ylabel("steady force F / F_max")
    ax.set_title("Valve curves on the simulator's test stand (joint held still, simple PWM)")
    ax.set_xlim(0, 100)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
