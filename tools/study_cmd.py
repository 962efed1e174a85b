"""`robot3 study NAME [--json] [--out DIR]`: reproductions of the seed's section 6.2 studies.

- `valve-timing`: commanded vs actual valve open/close times over duty 1..100 % at
  `llc.pwm_hz` (Figure 31).
- `valve-curve`: steady-state F/F_max vs duty at `--pwm-hz` (default 50), with the seed's
  sigmoid Eq. (20) fitted (Figure 13).
- `pulse-schemes`: open-loop frequency response of the Figure 37 rig under each pulse
  scheme, magnitudes normalised with each scheme's own valve curve (Figure 39).
- `joint-step`: a middle-leg joint's 10 deg step in air under the LLC's spring law: rise
  time, overshoot, steady-state error and the stiffness reachable at damping ratio 0.5 for P,
  P + coactivation, P + lead, both, and P under predicted PWM (Figures 40-41,
  section 6.2). `sim_backend.joint_study` gives the conditions.
- `gait`: the footfall pattern (swing bars per leg) of the Cruse leg coordination (seed
  Appendix) at a fast speed (a tripod, Figure 23) and a slow one (`hlc.gait.study`).
- `ik-srm`: the seed's simple redundant manipulator (section 5.4): the loci of Figure 16 and the
  paths of Figure 17's methods and of the exact MMP method (`hlc.ik.srm.srm_study`).

The computation is `sim_backend.studies` (its docstring gives every convention). `--json`
prints exactly one JSON object; `--out DIR` writes `DIR/<study>.png` (Agg backend, no display).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from config import Robot3Config
from tools.common import config_from, emit_json
from tools.errors import UsageError

STUDIES = ("valve-timing", "valve-curve", "pulse-schemes", "joint-step", "ik-srm", "gait")


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("name", choices=STUDIES, help="which study")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="write the study's plot as DIR/<study>.png (created if missing)")
    parser.add_argument("--pwm-hz", type=int, default=50,
                        help="valve-curve: PWM frequency of the curve (default 50, as the seed)")
    parser.add_argument("--freqs", metavar="HZ,HZ,...", default=None,
                        help="pulse-schemes: drive frequencies (default 10 log-spaced, 0.5..20 Hz)")
    parser.add_argument("--amplitude", type=float, default=0.3,
                        help="pulse-schemes: force amplitude around 0.5 F_max (default 0.3)")
    parser.add_argument("--joint", default="L2.ctf", help="joint-step: the stepped joint (default L2.ctf)")
    parser.add_argument("--passive-damping", type=float, default=0.3, metavar="NMS",
                        help="joint-step: the plant's passive joint damping, N m s/rad (default 0.3)")
    parser.add_argument("--coactivation", type=float, default=35.0, metavar="PCT",
                        help="joint-step: coactivation duty of the coactivated laws (default 35)")


def compute(name: str, cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from sim_backend import studies

    if name == "valve-timing":
        return studies.valve_timing(cfg)
    if name == "valve-curve":
        if not 50 <= args.pwm_hz <= 100 or cfg.llc.tick_hz % args.pwm_hz:
            raise UsageError(f"--pwm-hz must be 50..100 and divide llc.tick_hz {cfg.llc.tick_hz}")
        return studies.valve_curve(cfg, pwm_hz=args.pwm_hz)
    if name == "joint-step":
        return _joint_step(cfg, args)
    if name == "ik-srm":
        return _ik_srm()
    if name == "gait":
        return _gait(cfg)
    if not 0.0 < args.amplitude <= 0.5:
        raise UsageError("--amplitude must be in (0, 0.5]")
    freqs = studies.DEFAULT_FREQS_HZ if args.freqs is None else _freqs(args.freqs)
    return studies.pulse_schemes(cfg, freqs_hz=freqs, amplitude=args.amplitude)


def _joint_step(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from sim_backend.joint_study import joint_step_study
    from tools.progress import ProgressBar

    if args.joint not in {j.name for j in cfg.robot.joints}:
        raise UsageError(f"--joint {args.joint!r}: no such joint in the config")
    if not 0.0 <= args.passive_damping <= 10.0:
        raise UsageError("--passive-damping must be 0..10 N m s/rad")
    if not 0.0 <= args.coactivation <= 100.0:
        raise UsageError("--coactivation must be 0..100 %")
    bar = ProgressBar("joint-step", unit="sweeps")
    try:
        return joint_step_study(cfg, joint=args.joint, passive_damping=args.passive_damping,
                                coactivation=args.coactivation,
                                progress=lambda done, total: bar.update(done, total))
    finally:
        bar.close()


def _ik_srm() -> dict[str, Any]:
    """`ik-srm`: the seed's simple redundant manipulator, Figures 16-17 (hlc.ik.srm.srm_study)."""
    from hlc.ik.srm import srm_study

    return srm_study()


def _gait(cfg: Robot3Config) -> dict[str, Any]:
    """`gait`: the Cruse network's footfall pattern at two speeds (hlc.gait.study)."""
    from hlc.gait.study import gait_study

    return gait_study(cfg.hlc.gait)


def plot_gait(fig: dict[str, Any], path: Path) -> None:
    from hlc.gait.study import plot_gait_study

    plot_gait_study(fig, path)


def _freqs(text: str) -> tuple[float, ...]:
    try:
        freqs = tuple(float(f) for f in text.split(",") if f.strip())
    except ValueError as exc:
        raise UsageError(f"--freqs: {exc}") from None
    if not freqs or any(not 0.0 < f <= 100.0 for f in freqs):
        raise UsageError("--freqs: give frequencies in (0, 100] Hz, comma separated")
    return tuple(sorted(freqs))


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    start = time.perf_counter()
    figures = compute(args.name, cfg, args)
    wall_s = time.perf_counter() - start
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"{args.name}.png"
        PLOTS[args.name](figures, path)
        if not args.json:
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        emit_json(figures)
    else:
        _print(args.name, figures)
        print(f"computed in {wall_s:.2f} s wall")
    return 0


# ---- text output ----------------------------------------------------------------------------
def _print(name: str, fig: dict[str, Any]) -> None:
    if name == "gait":
        from hlc.gait.study import format_gait_study

        print(format_gait_study(fig))
    elif name == "ik-srm":
        _print_ik_srm(fig)
    elif name == "valve-timing":
        print(f"valve timing at {fig['pwm_hz']} Hz (fractions of the period after energize)")
        print(f"{'duty %':>7} {'open':>8} {'close':>8}")
        for p in fig["points"]:
            print(f"{p['duty']:7d} {_num(p['open']):>8} {_num(p['close']):>8}")
    elif name == "valve-curve":
        print(f"valve curve at {fig['pwm_hz']} Hz: zero force up to {fig['zero_force_duty']} % "
              f"(seed: ~{fig['seed_zero_force_duty']:g} %)")
        if fig["sigmoid"]:
            s = fig["sigmoid"]
            print(f"Eq. (20) fit: a={s['a']:.4g} b={s['b']:.4g} c={s['c']:.4g} e={s['e']:.4g} "
                  f"rms={s['rms']:.3g}")
        for p in fig["points"]:
            if p["duty"] % 5 == 0:
                print(f"{p['duty']:7d} % {p['force']:8.4f}")
    elif name == "joint-step":
        print(f"{fig['joint']} {fig['step_deg']:g} deg step in air, {fig['pwm_hz']} Hz PWM, plant passive "
              f"damping {fig['passive_damping']:g} N m s/rad, coactivation {fig['coactivation']:g} %, "
              f"lead zero/pole {fig['lead'][0]:g}/{fig['lead'][1]:g} rad/s")
        print(f"{'law':>14} {'K@zeta>=0.5':>12} {'rise s':>8} {'overshoot %':>12} {'error deg':>10}"
              f"   at K={fig['common_stiffness']:g}: {'rise s':>7} {'os %':>6} {'err':>6}")
        for law, k in fig["reachable_stiffness"].items():
            r = fig["at_reachable"][law] or {}
            c = fig["at_common_stiffness"][law]
            print(f"{law:>14} {_num(k):>12} {_num(r.get('rise_time_s')):>8} "
                  f"{_num(r.get('overshoot_pct')):>12} "
                  f"{_num(r.get('steady_state_error_deg')):>10}   {'':>8}{_num(c['rise_time_s']):>7} "
                  f"{_num(c['overshoot_pct']):>6} {_num(c['steady_state_error_deg']):>6}")
        print(f"lead: {_num(fig['lead_stiffness_ratio'])}x the stiffness (coactivated: "
              f"{_num(fig['lead_stiffness_ratio_coactivated'])}x); predicted vs simple PWM: "
              f"{_num(fig['predicted_vs_simple_stiffness_ratio'])}x")
    else:
        print("phase (deg) / normalised magnitude vs frequency")
        keys = list(fig["phase_deg"])
        print(f"{'Hz':>7} " + " ".join(f"{k:>16}" for k in keys))
        for i, f in enumerate(fig["freq_hz"]):
            cells = [f"{fig['phase_deg'][k][i]:8.1f}/{fig['magnitude'][k][i]:6.3f}" for k in keys]
            print(f"{f:7.3f} " + " ".join(f"{c:>16}" for c in cells))


def _print_ik_srm(fig: dict[str, Any]) -> None:
    m = fig["mmp"]
    print(f"SRM (seed section 5.4): x_d {fig['params']['x_start']:g} -> {fig['params']['x_goal']:g}; MMP "
          f"max deviation from the primary locus {m['max_deviation_from_primary_rad']:.2e} rad, "
          f"max |phi| {m['max_abs_phi']:.2e}, max Eq. (25) residual {m['max_equilibrium_residual']:.2e}")
    for s in fig["ja_singular"]:
        print(f"J_A singular on the secondary locus at theta = ({s['theta'][0]:.3f}, {s['theta'][1]:.3f}), "
              f"x = {s['x']:.3f}")
    print(f"{'method':>20} {'final theta':>18} {'x':>8} {'max dev':>8} {'final dev':>9} ends on")
    for name, r in fig["methods"].items():
        th = r["final_theta"]
        print(f"{name:>20} ({th[0]:7.4f},{th[1]:7.4f}) {r['final_x']:8.4f} {r['max_distance_primary']:8.4f} "
              f"{r['final_distance_primary']:9.2e} {r['ends_on']}")


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


# ---- plots ----------------------------------------------------------------------------------
def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_valve_timing(fig: dict[str, Any], path: Path) -> None:
    plt = _pyplot()
    points = fig["points"]
    duty = [p["duty"] for p in points]
    figure, ax = plt.subplots(figsize=(9, 6))
    ax.plot(duty, [0.0] * len(duty), color="black", lw=3, label="energize command (t = 0)")
    ax.plot(duty, [d / 100.0 for d in duty], color="tab:gray", lw=3,
            label="de-energize command (t = duty)")
    ax.plot(duty, [1.0] * len(duty), color="black", lw=1, ls=":", label="next energize command")
    ax.plot(duty, [_nan(p["open"]) for p in points], color="tab:green", lw=1.5, marker=".",
            label="valve actually opens")
    ax.plot(duty, [_nan(p["close"]) for p in points], color="tab:red", lw=1.5, marker=".",
            label="valve actually closes")
    ax.axvspan(98, 100, color="tab:orange", alpha=0.15, label="stays open (no open/close)")
    ax.set_xlabel("commanded duty cycle (%)")
    ax.set_ylabel("time after the energize command (fraction of the PWM period)")
    ax.set_title(f"Valve delays: commanded vs actual open/close at {fig['pwm_hz']} Hz PWM "
                 "(steady state; cf. seed Figure 31)")
    ax.set_xlim(0, 100)
    ax.set_ylim(-0.02, 1.1)
    ax.grid(True, alpha=0.4)
    ax.legend(loc="upper left", fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def plot_valve_curve(fig: dict[str, Any], path: Path) -> None:
    import numpy as np

    from sim_backend.studies import sigmoid

    plt = _pyplot()
    duty = [p["duty"] for p in fig["points"]]
    force = [p["force"] for p in fig["points"]]
    grid = np.linspace(0.0, 100.0, 401)
    figure, ax = plt.subplots(figsize=(9, 6))
    ax.plot(duty, force, "o", ms=3.5, color="tab:blue", label="valve model, steady state")
    s = fig["sigmoid"]
    if s:
        ax.plot(grid, sigmoid(grid, s["a"], s["b"], s["c"], s["e"]), color="tab:red",
                label=(f"Eq. (20) fit from {fig['sigmoid_fit_from_duty']} %: a={s['a']:.3g}, "
                       f"b={s['b']:.3g}, c={s['c']:.3g}, e={s['e']:.3g}"))
    seed = fig["seed_sigmoid"]
    ax.plot(grid, sigmoid(grid, seed["a"], seed["b"], seed["c"], seed["e"]), color="tab:gray",
            ls="--", label="seed's Eq. (20): 1.03/(1+exp(4.3-0.1D)) - 0.13")
    ax.axvline(fig["zero_force_duty"], color="tab:blue", ls=":",
               label=f"model: no force up to {fig['zero_force_duty']} %")
    ax.axvline(fig["seed_zero_force_duty"], color="tab:gray", ls=":",
               label=f"seed: no force below ~{fig['seed_zero_force_duty']:g} %")
    ax.set_xlabel("commanded duty cycle (%)")
    ax.set_ylabel("steady-state force F / F_max (-)")
    ax.set_title(f"Valve curve at {fig['pwm_hz']} Hz PWM (one chamber, rod held; cf. seed Figure 13)")
    ax.set_xlim(0, 100)
    ax.set_ylim(-0.15, 1.05)
    ax.grid(True, alpha=0.4)
    ax.legend(loc="upper left", fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


LABELS = {
    "simple_50": "simple PWM 50 Hz",
    "simple_100": "simple PWM 100 Hz",
    "continuous_50": "continuous PWM 50 Hz",
    "predicted_50": "predicted PWM 50 Hz",
    "pfm_10ms": "PFM 10 ms pulses",
    "pfm_5ms": "PFM 5 ms pulses",
}


def plot_pulse_schemes(fig: dict[str, Any], path: Path) -> None:
    plt = _pyplot()
    freqs = fig["freq_hz"]
    figure, (mag_ax, ph_ax) = plt.subplots(2, 1, figsize=(9, 8), sharex=True)
    for key, phases in fig["phase_deg"].items():
        label = LABELS.get(key, key)
        mags = fig["magnitude"][key]
        mag_ax.plot(freqs, [20.0 * math.log10(max(m, 1e-9)) for m in mags], marker="o", ms=3,
                    label=label)
        ph_ax.plot(freqs, phases, marker="o", ms=3, label=label)
    mag_ax.set_xscale("log")
    mag_ax.set_ylabel("normalised magnitude (dB)")
    figure.suptitle("Open-loop response of the Figure 37 rig (joint 0) per pulse scheme\n"
                    "magnitudes normalised by each scheme's own valve curve; cf. seed Figure 39",
                    fontsize=11)
    mag_ax.grid(True, which="both", alpha=0.4)
    mag_ax.legend(fontsize=9)
    ph_ax.set_xlabel("drive frequency (Hz)")
    ph_ax.set_ylabel("phase of mass position vs command (deg)")
    ph_ax.grid(True, which="both", alpha=0.4)
    ph_ax.legend(fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def plot_joint_step(fig: dict[str, Any], path: Path) -> None:
    plt = _pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
    for ax, suffix, title in ((axes[0], "@reachable", "each law at its reachable stiffness (zeta 0.5)"),
                              (axes[1], "@common", f"all at K = {fig['common_stiffness']:g} N m/rad")):
        for name, trace in fig["traces"].items():
            if not name.endswith(suffix):
                continue
            law = name[: -len(suffix)]
            k = fig["reachable_stiffness"][law] if suffix == "@reachable" else fig["common_stiffness"]
            ax.plot(trace["t_s"], trace["angle_deg"], label=f"{law} (K={k:g})")
        ax.axhline(fig["step_deg"], color="k", lw=0.6, ls="--")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("time after the step (s)")
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize=8)
    axes[0].set_ylabel(f"{fig['joint']} angle change (deg)")
    figure.suptitle(f"{fig['joint']}: {fig['step_deg']:g} deg step in air under the LLC's spring law "
                    "(cf. seed Figures 40-41)", fontsize=11)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def plot_ik_srm(fig: dict[str, Any], path: Path) -> None:
    """Figures 16-17 in one: the x manifolds (Eq. 27), both loci, the J_A singularity, the paths."""
    import numpy as np

    plt = _pyplot()
    prm = fig["params"]
    t1 = np.linspace(prm["theta1_range"][0], prm["theta1_range"][1], 241)
    t2 = np.linspace(prm["theta2_range"][0], prm["theta2_range"][1], 241)
    g1, g2 = np.meshgrid(t1, t2)
    x = prm["l1"] * np.cos(g1) + prm["l2"] * np.cos(g1 + g2)
    figure, ax = plt.subplots(figsize=(8, 8))
    cs = ax.contour(g1, g2, x, levels=np.arange(-1.8, 1.81, 0.2), colors="lightgray", linewidths=0.8)
    ax.clabel(cs, fmt="%.1f", fontsize=7)
    styles = (("primary", dict(color="black", lw=2.5)), ("secondary", dict(color="gray", lw=2.5, ls="--")))
    for key, style in styles:
        pts = np.array(fig["loci"][key])
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], label=f"{key} locus (Eq. 33)", **style)
    for s in fig["ja_singular"]:
        ax.plot(*s["theta"], marker="X", ms=11, color="tab:red", ls="none",
                label=f"J_A singular (x = {s['x']:.2f})")
    colors = {"quasi_static": "tab:blue", "seraji": "tab:green", "min_joint_velocity": "tab:orange",
              "mmp": "tab:purple"}
    for name, r in fig["methods"].items():
        pts = np.array(r["path"])
        ax.plot(pts[:, 0], pts[:, 1], color=colors.get(name), lw=1.5, ls=":" if name == "mmp" else "-",
                label=f"{name} (ends {r['final_distance_primary']:.1e} rad from primary)")
    ax.plot(*prm["theta_bar"], "ko", ms=6, label="unloaded equilibrium (x = 1)")
    ax.set_xlim(*prm["theta1_range"])
    ax.set_ylim(*prm["theta2_range"])
    ax.set_xlabel("theta1 (rad)")
    ax.set_ylabel("theta2 (rad)")
    dev = fig["mmp"]["max_deviation_from_primary_rad"]
    ax.set_title(f"SRM: x = {prm['x_start']:g} -> {prm['x_goal']:g}, k1 = k2 = 1 (cf. seed Figures 16-17)\n"
                 f"MMP max deviation from the primary locus {dev:.1e} rad",
                 fontsize=10)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


PLOTS = {
    "valve-timing": plot_valve_timing,
    "valve-curve": plot_valve_curve,
    "pulse-schemes": plot_pulse_schemes,
    "joint-step": plot_joint_step,
    "ik-srm": plot_ik_srm,
    "gait": plot_gait,
}
