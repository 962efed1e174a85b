"""`robot3 study gait`: the footfall pattern of the Cruse network at a fast and a slow speed.

The fast speed is the one at which a stance from the AEP to the nominal PEP lasts as long as a
swing (``stance_length_m / swing_duration_s``: a tripod, as in the seed's air-walking, Figure
23); the slow one is an eighth of it. Both runs start from the same fixed leg positions, run
`DURATION_CYCLES` uncoupled step periods, and are measured over the second half.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from config.schema import GaitConfig
from hlc.gait.analysis import mean_swinging, neighbour_overlap, relative_phases, swing_onsets
from hlc.gait.cruse import LEGS, CruseNetwork, simulate

START = (0.9, 0.1, 0.4, 0.7, 0.2, 0.6)  # L1 R1 L2 R2 L3 R3, normalised (1 AEP, 0 nominal PEP)
DT = 0.01
DURATION_CYCLES = 16
WINDOW_CYCLES = 3  # plotted


def _run(cfg: GaitConfig, speed: float) -> dict[str, Any]:
    period = cfg.stance_length_m / speed + cfg.swing_duration_s  # uncoupled step period
    duration = DURATION_CYCLES * period
    times, swing = simulate(CruseNetwork(cfg, positions=START), duration, DT, speed)
    half = times > duration / 2
    onsets = swing_onsets(times, swing)
    phases = relative_phases(onsets, 0, after=duration / 2)
    shown = times >= duration - WINDOW_CYCLES * period
    bars: dict[str, list[list[float]]] = {}
    for i, leg in enumerate(LEGS):
        s, t = swing[shown, i], times[shown]
        edges = np.flatnonzero(np.diff(np.concatenate(([False], s, [False])).astype(int)))
        bars[leg] = [[float(t[a]), float(t[min(b, len(t) - 1)])] for a, b in zip(edges[::2], edges[1::2],
                                                                                   strict=True)]
    return {
        "speed_m_s": speed,
        "uncoupled_period_s": period,
        "duration_s": duration,
        "mean_swinging": mean_swinging(swing[half]),
        "max_swinging": int(swing[half].sum(axis=1).max()),
        "duty_factor": {leg: float(1.0 - swing[half, i].mean()) for i, leg in enumerate(LEGS)},
        "phase_vs_L1": {leg: (None if np.isnan(p) else float(p))
                        for leg, p in zip(LEGS, phases, strict=True)},
        "neighbour_overlaps": [list(o) for o in neighbour_overlap(swing)],
        "window_s": [float(times[shown][0]), float(times[shown][-1])],
        "swing_bars": bars,
    }


def gait_study(cfg: GaitConfig) -> dict[str, Any]:
    fast = cfg.stance_length_m / cfg.swing_duration_s
    return {
        "start_positions": dict(zip(LEGS, START, strict=True)),
        "dt_s": DT,
        "runs": {"fast": _run(cfg, fast), "slow": _run(cfg, fast / 8.0)},
    }


def format_gait_study(fig: dict[str, Any]) -> str:
    lines = ["Cruse coordination: swing-onset phase vs L1 (second half of each run)"]
    lines.append(f"{'run':>5} {'m/s':>6} {'mean swinging':>14} " + " ".join(f"{leg:>5}" for leg in LEGS))
    for name, r in fig["runs"].items():
        cells = " ".join("    -" if p is None else f"{p:5.2f}" for p in r["phase_vs_L1"].values())
        lines.append(f"{name:>5} {r['speed_m_s']:6.3f} {r['mean_swinging']:14.2f} {cells}")
        if r["neighbour_overlaps"]:
            lines.append(f"      neighbours in swing together: {r['neighbour_overlaps']}")
    return "\n".join(lines)


def plot_gait_study(fig: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = fig["runs"]
    figure, axes = plt.subplots(len(runs), 1, figsize=(9, 2.2 * len(runs) + 0.6))
    for ax, (name, r) in zip(np.atleast_1d(axes), runs.items(), strict=True):
        for row, leg in enumerate(LEGS):
            spans = [(a, max(b - a, DT)) for a, b in r["swing_bars"][leg]]
            ax.broken_barh(spans, (row - 0.4, 0.8), color="tab:blue" if leg in ("L1", "R2", "L3") else
                           "tab:orange")
        ax.set_yticks(range(len(LEGS)), LEGS)
        ax.invert_yaxis()
        ax.set_xlim(*r["window_s"])
        ax.set_title(f"{name}: {r['speed_m_s']:.3f} m/s, mean {r['mean_swinging']:.2f} legs in swing "
                     "(bars = swing)", fontsize=9)
        ax.set_xlabel("time (s)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
