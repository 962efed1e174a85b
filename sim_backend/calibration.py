"""Valve-curve calibration on the simulator's valve stand, and how much it helps.

`calibrate(cfg)` measures every valve's steady F/F_max over a duty grid (`valve_stand`), turns
each into the LLC's per-valve look-up table (`llc.control.valve_curve.ValveCurves`, the seed's
section 4.2), and checks both curve sets the way the LLC uses them: for target forces, the
duty each set commands (Eq. (21) alone, or the valve's table), run on the stand through the
LLC's scheduler and quantiser, and the steady force that results. At a held joint torque is
force times a fixed moment arm, so the relative force error is the joint's relative torque
error.

The check runs with the LLC's duty dithering on (`llc.duty_dither`, whatever the config says:
the stand's steady force is a mean over 100 whole periods, whole dither cycles), and the tables
once more with it off: whole-percent rounding, whose floor on the steepest valves
(`resolution_limit_pct`, the best any whole-percent duty does on the stand's own curve) is
above 5 % at F/F_max = 0.3. Eq. (21) is checked with dithering on too.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from config.schema import Robot3Config
from llc.control.valve_curve import ValveCurves, eq20, eq21
from sim_backend.valve_stand import ValveStand, measure_curves

DUTY_GRID = tuple(range(101))  # the LLC's 1 % resolution: a coarser grid left 5.1 % on one seed
# F/F_max targets of the check: the working range of a posture controller; below ~0.3 one
# percent of duty (the LLC's resolution) is already more than 5 % of the force
TARGETS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8)


@dataclass
class CalibrationResult:
    curves: ValveCurves
    grid: tuple[int, ...]
    measured: list[list[float]]  # [valve][grid index]
    eq20_distance: list[float]  # per valve: max |measured - Eq. (20)| over the grid
    error_eq21_pct: list[float] = field(default_factory=list)  # per valve, worst over TARGETS
    error_calibrated_pct: list[float] = field(default_factory=list)  # with dithering
    error_calibrated_no_dither_pct: list[float] = field(default_factory=list)
    # per valve, worst over TARGETS of the best any whole-percent duty does on the stand's own
    # curve: the floor the LLC's 1 % resolution sets, whatever the curves
    resolution_limit_pct: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        worst = max(range(len(self.eq20_distance)), key=lambda k: self.eq20_distance[k])
        calibrated = sorted(self.error_calibrated_pct)
        return {
            "max_torque_error_pct_eq21": max(self.error_eq21_pct),
            "max_torque_error_pct_calibrated": max(self.error_calibrated_pct),
            "median_torque_error_pct_calibrated": calibrated[len(calibrated) // 2],
            "max_torque_error_pct_calibrated_no_dither": max(self.error_calibrated_no_dither_pct),
            # the floor of whole-percent duty without dithering (dithering goes below it)
            "max_torque_error_pct_resolution_limit": max(self.resolution_limit_pct),
            "duty_dither": True,  # the check's calibrated and Eq. (21) figures are dithered
            "targets": list(TARGETS),
            "valves": len(self.eq20_distance),
            "duty_grid": [self.grid[0], self.grid[-1], self.grid[1] - self.grid[0]],
            "max_distance_from_eq20": max(self.eq20_distance),
            "valve_farthest_from_eq20": worst,
            "per_valve": [{"valve": k, "distance_from_eq20": round(d, 4),
                           "error_pct_eq21": round(e, 2), "error_pct_calibrated": round(c, 2),
                           "error_pct_calibrated_no_dither": round(u, 2)}
                          for k, (d, e, c, u) in enumerate(zip(
                              self.eq20_distance, self.error_eq21_pct, self.error_calibrated_pct,
                              self.error_calibrated_no_dither_pct, strict=True))],
        }


def tables_from(grid: Sequence[int], measured: Sequence[Sequence[float]]) -> ValveCurves:
    """The LLC's curve set from measurements: each valve's force made non-decreasing (the
    stand's last digits can dither on a flat stretch), its table over the grid."""
    curves = ValveCurves(len(measured))
    for k, forces in enumerate(measured):
        mono, best = [], 0.0
        for f in forces:
            best = max(best, f)
            mono.append(best)
        curves.set_table(k, [float(d) for d in grid], mono)
    return curves


def _errors(stand: ValveStand, duty_of: Callable[[int, float], float],
            dither: bool = True) -> list[float]:
    """Per valve, the worst relative steady force error (%) over TARGETS of the float duties
    `duty_of(valve, target)` as the LLC drives them (its quantiser, dithered or not)."""
    worst = [0.0] * stand.valves
    for target in TARGETS:
        got = stand.run([duty_of(k, target) for k in range(stand.valves)], llc=True, dither=dither).force
        for k, f in enumerate(got):
            worst[k] = max(worst[k], 100.0 * abs(f - target) / target)
    return worst


def valve_tables(cfg: Robot3Config, grid: Sequence[int] = DUTY_GRID,
                 progress: Callable[[int, int], None] | None = None) -> tuple[list[list[float]], ValveCurves]:
    """Every valve measured on the stand over `grid`, and the LLC's tables from them: the
    curves `robot3 calibrate valves` writes (and `robot3 sweep`'s calibrated runs walk on),
    without the check of what they buy."""
    measured = measure_curves(cfg, grid, progress)
    return measured, tables_from(grid, measured)


def calibrate(cfg: Robot3Config, grid: Sequence[int] = DUTY_GRID,
              progress: Callable[[int, int], None] | None = None) -> CalibrationResult:
    steps = len(grid) + 3 * len(TARGETS)

    def measured_progress(done: int, total: int) -> None:
        if progress is not None:
            progress(done, steps)

    measured, curves = valve_tables(cfg, grid, measured_progress)
    distance = [max(abs(f - eq20(d)) for d, f in zip(grid, forces, strict=True)) for forces in measured]
    result = CalibrationResult(curves, tuple(grid), measured, distance)
    stand = ValveStand(cfg)
    result.error_eq21_pct = _errors(stand, lambda k, target: eq21(target))
    if progress is not None:
        progress(len(grid) + len(TARGETS), steps)
    result.error_calibrated_pct = _errors(stand, lambda k, target: curves.curve(k).duty(target))
    if progress is not None:
        progress(len(grid) + 2 * len(TARGETS), steps)
    result.error_calibrated_no_dither_pct = _errors(
        stand, lambda k, target: curves.curve(k).duty(target), dither=False)
    if list(grid) == list(range(101)):
        result.resolution_limit_pct = [
            max(min(100.0 * abs(f - target) / target for f in forces) for target in TARGETS)
            for forces in measured]
    else:  # only a whole-percent grid shows every duty the LLC can command
        result.resolution_limit_pct = [0.0] * len(measured)
    if progress is not None:
        progress(steps, steps)
    return result
