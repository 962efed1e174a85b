"""The posture scenarios' figures, measured on the simulated plant's truth.

A judge watches one lockstep run: after every period it reads the plant's truth (body pose,
joint angles) and what the HLC commanded, and at the end returns its figures with the target
each is held to and whether it was reached. `robot3 sim --scenario NAME --speed max` prints
them and writes them to the HLC's log (/hlc/events, "figures: {...}").

- stand: the body's height at the end and its spread over the last 2 s after the rise (or less,
  in a shorter run), |roll|, |pitch|.
- shove: per shove of the plant's `sim.shoves`, the largest excursion of the body (x, y) from
  where it stood in the second before, the time until it stays within 6 mm again (target
  <= 1.5 s), and whether the centre of pressure the HLC's force distribution realised (the
  seed's "y cop" of Figures 8-9) moved toward the shove: its largest change in the first 0.3 s,
  against its mean in the second before, has the sign of the shove's y force.
- payload: every push-up's depth (max - min body height over its cycle; target >= 25 mm).
- airwalk: gait cycles (touch-downs of the leg with fewest; target >= 20) and every leg's
  foot path error: the distance of the actual foot (forward kinematics of the plant's joint
  angles, body frame) from the polyline of that leg's commanded foot set-points (target 5 mm),
  from the end of the first gait cycle (the legs catching up, the LLC's integrators winding up).
- walk: forward travel (target >= 1.5 m in 60 s of walking; a shorter run is reported, not
  judged), the path walked (body x, y once a second) and the heading's change, lowest height
  against half the standing height, largest |roll| and |pitch| (target < 20 deg).
- turn, square, terrain (steering): `hlc.steer_figures`, which also defines their `fell` and
  `success`.

Every scenario's figures include `fell` and `success` (bools), at any duration (the contract;
`robot3 sweep` counts them). `fell`: the body tilted past 20 deg (|roll| or |pitch|) at any
time, or, once risen (the rise's end plus 0.5 s), its height dropped below half the standing
height (walk: the height in the second before walking; stand, shove, payload: `hlc.stand`'s
target; airwalk: tilt only, the body is held in the air). `success` is the scenario's
target held over the part of it the run reached, and no fall:
- stand: `reached` (height at the end above 0.18 m, spread of the last 2 s under 6 mm); a run
  that ends before the robot has risen is no success;
- shove: every shove whose 2.5 s window ended within the run was recovered within 1.5 s with
  the centre of pressure moving toward it (no such shove yet: not falling is the success);
- payload: every push-up completed within the run was at least 25 mm deep;
- airwalk: the worst foot path error, from the end of the first gait cycle, within 5 mm (a run
  that ends within the first cycle has nothing judged: no success);
- walk: the forward travel keeps the target's pace (1.5 m per 60 s of walking, pro rata; before
  walking begins, not falling is the success).
`reached` stays each figure's own verdict at full length (None where a shorter run is not
judged). Each judge lists its figures in `FIGURES` with which end of each is the worse one
(`robot3 sweep`'s columns and summary), and names in `PRIMARY` the one a sweep plots.

Two clocks: shoves happen in the plant's time (from its t = 0); the behaviours' windows (the
rise, the push-ups, the start of walking) in the behaviour's, which starts at the first period
the HLC commands. Each row carries both.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Protocol

import numpy as np
import numpy.typing as npt

from hal import Hal
from hlc.ik.srm import distance_to_polyline
from hlc.posture_scenarios import PostureScenario
from kinematics.legs import LegKinematics

Array = npt.NDArray[np.float64]


class PlantTruth(Protocol):
    """What a judge reads of the plant: the `sim` HAL in lockstep, or `hal.plant_shm.TruthView`
    of a plant in its own process (which also says its own time, `plant_time_s`)."""

    def body_pose(self) -> tuple[float, ...]: ...


RETURN_MM = 6.0
WINDOW_S = 2.5  # after a shove: the return is looked for this long
COLUMNS = 10  # t (behaviour), x, y, z, roll, pitch, yaw, cop_x, cop_y, t (plant)
TILT_DEG = 20.0  # |roll| or |pitch| beyond this: the robot fell (every scenario's rule)
SAG = 0.5  # once risen, the body below this fraction of the standing height: it fell
# which end of a figure is the worse one: "max" (an error, a tilt), "min" (distance walked);
# "" for what is not summarised (a verdict, a target, a list, a reason)
MAX: str = "max"
MIN: str = "min"
NONE: str = ""
VERDICTS: dict[str, str] = {"fell": NONE, "success": NONE, "reached": NONE, "why": NONE}


def fell_from(a: Array, risen_t: float, standing_m: float | None) -> bool:
    """The contract's `fell` on the judge's rows `a`: tilted past TILT_DEG at any time, or
    (with `standing_m`) lower than SAG of it from behaviour time `risen_t` on."""
    if not len(a):
        return False
    tilt = math.degrees(float(np.max(np.abs(a[:, 4:6]))))
    if not tilt < TILT_DEG:  # nan (a plant that blew up) is a fall too
        return True
    up = a[a[:, 0] >= risen_t, 3]
    return standing_m is not None and len(up) > 0 and not float(up.min()) > SAG * standing_m


class TruthRows:
    """The judge's rows in one float64 array, allocated and written through up front for the
    periods the run is expected to last, so a long real-time run's memory stays flat (a list of
    tuples grew the HLC by about 2 MB a minute); past that it doubles."""

    def __init__(self, periods: int = 0) -> None:
        self._a = np.full((max(periods, 256), COLUMNS), np.nan)  # full, not empty: pages touched now
        self._n = 0

    def append(self, row: tuple[float, ...]) -> None:
        if self._n == len(self._a):
            self._a = np.concatenate([self._a, np.full_like(self._a, np.nan)])
        self._a[self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def array(self) -> Array:
        """The rows so far (a view: the judges read it, a test may edit it)."""
        return self._a[:self._n]


class Judge:
    """Collects truth rows; subclasses compute the figures. This class judges `stand`."""

    FIGURES: ClassVar[dict[str, str]] = {
        "height_end_m": NONE, "height_spread_last_2s_mm": MAX, "max_abs_roll_deg": MAX,
        "max_abs_pitch_deg": MAX, **VERDICTS}
    PRIMARY: ClassVar[str] = "height_spread_last_2s_mm"

    def __init__(self, scenario: PostureScenario, periods: int = 0) -> None:
        self.scenario = scenario
        self.dt = scenario.dt
        self.rows = TruthRows(periods)  # `periods`: how long the run is expected to last

    def observe(self, period: int, hal: Hal | PlantTruth) -> None:
        x, y, z, roll, pitch, yaw = hal.body_pose()  # type: ignore[union-attr]
        last = self.scenario.controller.last
        cop = last.posture.cop if last is not None and last.posture is not None else (math.nan, math.nan)
        t = last.t if last is not None else -math.inf
        # the plant's time: in lockstep the period's end; a plant in its own process says its own
        plant_t = getattr(hal, "plant_time_s", None)
        tp = (period + 1) * self.dt if plant_t is None else plant_t
        self.rows.append((t, x, y, z, roll, pitch, yaw, cop[0], cop[1], tp))

    def array(self) -> Array:
        a = self.rows.array()
        return a[np.isfinite(a[:, 0])]  # from the HLC's first command on

    def risen_s(self) -> float:
        """Behaviour time from which the robot should be up (the rise's end, and half a second)."""
        return float(getattr(self.scenario.behaviour, "rise_s", 0.0)) + 0.5

    def standing_m(self) -> float | None:
        """The height a fall is measured against (None: height says nothing, tilt only)."""
        return self.scenario.cfg.hlc.stand.height_m

    def fell(self) -> bool:
        return fell_from(self.array(), self.risen_s(), self.standing_m())

    def figures(self) -> dict[str, Any]:
        a = self.array()
        if not len(a):
            return {"reached": False, "why": "no periods ran", "fell": False, "success": False}
        risen = self.risen_s()
        hold = a[a[:, 0] >= max(a[-1, 0] - 2.0, min(risen, a[-1, 0]))]  # the last 2 s once up
        out = {"height_end_m": float(a[-1, 3]), "height_spread_last_2s_mm": 1e3 * float(np.ptp(hold[:, 3])),
               "max_abs_roll_deg": math.degrees(float(np.max(np.abs(a[:, 4])))),
               "max_abs_pitch_deg": math.degrees(float(np.max(np.abs(a[:, 5]))))}
        out["reached"] = out["height_end_m"] > 0.18 and out["height_spread_last_2s_mm"] < 6.0
        out["fell"] = self.fell()
        out["success"] = bool(out["reached"]) and not out["fell"]
        return out


class ShoveJudge(Judge):
    FIGURES: ClassVar[dict[str, str]] = {
        "shoves": NONE, "shoves_judged": NONE, "return_s_max": MAX, "target_return_s": NONE,
        "cop_toward_every_shove": NONE, **VERDICTS}
    PRIMARY: ClassVar[str] = "return_s_max"

    def figures(self) -> dict[str, Any]:
        a = self.array()
        tp = a[:, 9] if len(a) else a
        shoves = [s for s in self.scenario.cfg.sim.shoves if s[0] + WINDOW_S <= tp[-1]] if len(a) else []
        per = []
        for t0, _, fy, _, _ in shoves:
            before = a[(tp >= t0 - 1.0) & (tp < t0)]
            after = a[(tp >= t0) & (tp < t0 + WINDOW_S)]
            if not len(before) or not len(after):
                continue
            home = before[:, 1:3].mean(axis=0)
            dev = 1e3 * np.hypot(after[:, 1] - home[0], after[:, 2] - home[1])
            outside = after[dev > RETURN_MM, 9]
            back = float(outside[-1] - t0) if len(outside) else 0.0
            base = before[np.isfinite(before[:, 8]), 8]
            early = after[after[:, 9] < t0 + 0.3, 8]
            early = early[np.isfinite(early)] - (base.mean() if len(base) else 0.0)
            cop_extreme = float(early[np.argmax(np.abs(early))]) if len(early) else math.nan
            per.append({"time_s": t0, "force_y_n": fy, "max_excursion_mm": float(dev.max()),
                        "return_s": back, "cop_y_change_m": cop_extreme,
                        "cop_toward_shove": bool(math.copysign(1.0, cop_extreme) == math.copysign(1.0, fy))
                        if math.isfinite(cop_extreme) else False})
        worst = max((p["return_s"] for p in per), default=math.inf)
        held = all(p["return_s"] <= 1.5 and p["cop_toward_shove"] for p in per)
        fell = self.fell()
        return {"shoves": per, "shoves_judged": len(per), "return_s_max": worst, "target_return_s": 1.5,
                "cop_toward_every_shove": bool(per) and all(p["cop_toward_shove"] for p in per),
                "reached": bool(per) and held, "fell": fell, "success": held and not fell}


class PayloadJudge(Judge):
    FIGURES: ClassVar[dict[str, str]] = {
        "payload_kg": NONE, "standing_height_m": NONE, "pushup_depths_mm": NONE,
        "pushup_depth_min_mm": MIN, "target_depth_mm": NONE, "pushups": NONE, **VERDICTS}
    PRIMARY: ClassVar[str] = "pushup_depth_min_mm"

    def figures(self) -> dict[str, Any]:
        a = self.array()
        b = self.scenario.behaviour
        start, period, count = b.start_s, b.period_s, b.count  # type: ignore[attr-defined]
        depths = []
        for k in range(count):
            seg = a[(a[:, 0] >= start + k * period) & (a[:, 0] < start + (k + 1) * period)]
            if len(seg) > period / self.dt * 0.9:
                depths.append(1e3 * float(np.ptp(seg[:, 3])))
        stood = a[(a[:, 0] >= start - 1.0) & (a[:, 0] < start), 3]
        fell = self.fell()
        return {"payload_kg": self.scenario.cfg.sim.payload_kg,
                "standing_height_m": float(stood.mean()) if len(stood) else None,
                "pushup_depths_mm": depths, "pushup_depth_min_mm": min(depths) if depths else None,
                "target_depth_mm": 25.0, "pushups": len(depths),
                "reached": len(depths) >= count and bool(depths) and min(depths) >= 25.0,
                "fell": fell, "success": all(d >= 25.0 for d in depths) and not fell}


class AirwalkJudge(Judge):
    FIGURES: ClassVar[dict[str, str]] = {
        "legs": NONE, "gait_cycles": MIN, "path_error_max_mm": MAX, "target_path_error_mm": NONE,
        "target_cycles": NONE, **VERDICTS}
    PRIMARY: ClassVar[str] = "path_error_max_mm"

    def standing_m(self) -> float | None:
        return None  # the body is held in the air: only a tilt is a fall

    def __init__(self, scenario: PostureScenario, periods: int = 0) -> None:
        super().__init__(scenario, periods)
        self.kin = LegKinematics(scenario.cfg.robot)
        self.actual: list[Array] = []
        self.commanded: list[Array] = []
        self.swing: list[tuple[bool, ...]] = []

    def observe(self, period: int, hal: Hal | PlantTruth) -> None:
        super().observe(period, hal)
        last = self.scenario.controller.last
        if last is None or not last.plan.phase.startswith("air"):
            return
        self.actual.append(self.kin.foot_positions(np.asarray(hal.q)))  # type: ignore[union-attr]
        self.commanded.append(np.asarray(last.plan.feet, dtype=np.float64).copy())
        self.swing.append(tuple(not s for s in last.plan.stance))

    def figures(self) -> dict[str, Any]:
        fell = self.fell()
        if len(self.actual) < 10:
            return {"reached": False, "why": "the gait did not run", "fell": fell, "success": False}
        act, cmd = np.array(self.actual), np.array(self.commanded)
        sw = np.array(self.swing)
        # the first gait cycle (each leg's first touch-down, at least 1 s): the legs catch up
        # with the gait, and the integrators wind up to what the legs' weight needs
        first_td = [int(np.argmax(sw[:-1, i] & ~sw[1:, i])) + 1 for i in range(sw.shape[1])]
        settle = max(round(1.0 / self.dt), *first_td)
        if settle >= len(act):  # a run shorter than the first cycle: nothing to judge the paths on
            return {"reached": False, "why": "the run ended within the gait's first cycle", "fell": fell,
                    "success": False}
        legs = self.kin.legs
        per_leg, cycles = {}, []
        for i, leg in enumerate(legs):
            d = 1e3 * distance_to_polyline(act[settle:, i], cmd[:, i])
            touchdowns = int(np.sum(sw[:-1, i] & ~sw[1:, i]))
            cycles.append(touchdowns)
            per_leg[leg] = {"path_error_max_mm": float(d.max()),
                            "path_error_p95_mm": float(np.percentile(d, 95)),
                            "cycles": touchdowns}
        worst = max(v["path_error_max_mm"] for v in per_leg.values())
        return {"legs": per_leg, "gait_cycles": min(cycles), "path_error_max_mm": worst,
                "target_path_error_mm": 5.0, "target_cycles": 20,
                "reached": min(cycles) >= 20 and worst <= 5.0, "fell": fell,
                "success": worst <= 5.0 and not fell}


class WalkJudge(Judge):
    FIGURES: ClassVar[dict[str, str]] = {
        "walking_s": NONE, "travel_m": MIN, "speed_m_s": MIN, "path_m": NONE, "heading_change_deg": NONE,
        "standing_height_m": NONE, "lowest_height_m": MIN, "max_abs_roll_deg": MAX, "max_abs_pitch_deg": MAX,
        "target_travel_m": NONE, "heading_max_abs_change_deg": MAX, "lateral_drift_m_per_m": NONE,
        "heading_drift_deg": NONE, "target_heading_change_deg": NONE, **VERDICTS}
    PRIMARY: ClassVar[str] = "travel_m"
    TARGET_M, TARGET_S = 1.5, 60.0  # forward travel in 60 s of walking

    def figures(self) -> dict[str, Any]:
        a = self.array()
        start = self.scenario.behaviour.start_s  # type: ignore[attr-defined]
        walking = a[a[:, 0] >= start]
        if not len(walking):
            return self._before_walking(a, start)
        standing = a[(a[:, 0] >= start - 1.0) & (a[:, 0] < start), 3]
        h0 = float(standing.mean()) if len(standing) else float(a[0, 3])
        travel = float(walking[-1, 1] - walking[0, 1]) if len(walking) else 0.0
        low = float(walking[:, 3].min()) if len(walking) else math.nan
        roll = math.degrees(float(np.max(np.abs(walking[:, 4])))) if len(walking) else math.nan
        pitch = math.degrees(float(np.max(np.abs(walking[:, 5])))) if len(walking) else math.nan
        fell = not (low > 0.5 * h0 and roll < 20.0 and pitch < 20.0)
        seconds = float(walking[-1, 0] - walking[0, 0]) if len(walking) else 0.0
        # the path walked, not only the forward travel: an unheld heading walks a circle (a
        # 10-minute walk ends behind where it started); sampled once a second, so the body's
        # sway within a step is not counted as distance
        every = max(1, round(1.0 / self.dt))
        track = walking[::every, 1:3] if len(walking) else np.zeros((0, 2))
        if len(walking) and (len(walking) - 1) % every:
            track = np.vstack([track, walking[-1:, 1:3]])
        path = float(np.sum(np.hypot(*np.diff(track, axis=0).T))) if len(track) > 1 else 0.0
        yaw = np.unwrap(walking[:, 6]) if len(walking) else walking[:, 6]  # turns of more than 180 deg
        heading = math.degrees(float(yaw[-1] - yaw[0])) if len(walking) else math.nan
        out_heading = _heading_figures(walking, yaw, a[(a[:, 0] >= start - 1.0) & (a[:, 0] < start), 6])
        out: dict[str, Any] = {
            "walking_s": seconds, "travel_m": travel, "speed_m_s": travel / seconds if seconds else 0.0,
            "path_m": path, "heading_change_deg": heading,
            "standing_height_m": h0, "lowest_height_m": low, "max_abs_roll_deg": roll,
            "max_abs_pitch_deg": pitch, "fell": fell, "target_travel_m": self.TARGET_M,
            "success": not fell and travel >= self.TARGET_M * seconds / self.TARGET_S, **out_heading}
        if fell or seconds >= 59.0:
            out["reached"] = not fell and travel >= 1.5
        else:  # the figure is over 60 s of walking: a shorter run is reported, not judged
            out["reached"] = None
            out["why"] = "not judged: the figure needs 60 s of walking (--duration 63)"
        return out

    @staticmethod
    def _before_walking(a: Array, start: float) -> dict[str, Any]:
        """A run that ended before the walk began (standing up): nothing walked, and the robot
        fell only if it tipped (its height says nothing while it rises from the ground)."""
        roll = math.degrees(float(np.max(np.abs(a[:, 4])))) if len(a) else math.nan
        pitch = math.degrees(float(np.max(np.abs(a[:, 5])))) if len(a) else math.nan
        fell = len(a) > 0 and not (roll < 20.0 and pitch < 20.0)
        return {"walking_s": 0.0, "travel_m": 0.0, "speed_m_s": 0.0, "path_m": 0.0,
                "heading_change_deg": math.nan, "standing_height_m": float(a[-1, 3]) if len(a) else math.nan,
                "lowest_height_m": math.nan, "max_abs_roll_deg": roll, "max_abs_pitch_deg": pitch,
                "fell": fell, "success": not fell, "target_travel_m": 1.5,
                "reached": None, "why": f"not judged: the run ended before the walk began (at {start:g} s)"}


def _heading_figures(walking: Array, yaw: Array, standing_yaw: Array) -> dict[str, float]:
    """Issue 23's heading figures (target |heading change| <= 3 deg). The body yaws +-4 deg
    within every step (the stance tripod's push), so one sample at each end is as much the
    step's phase as the heading: `heading_drift_deg` is the mean heading over the walk's last
    2 s (about two steps) against the mean over the second of standing before it;
    `heading_max_abs_change_deg` the largest |change| from the walk's first sample, wobble
    and all. The lateral drift per metre walked: the end's displacement across the heading
    the robot stood at before the walk, over the displacement along it (+ = to the left)."""
    if not len(walking):
        return {"heading_max_abs_change_deg": math.nan, "lateral_drift_m_per_m": math.nan,
                "heading_drift_deg": math.nan}
    psi0 = float(np.mean(standing_yaw)) if len(standing_yaw) else float(yaw[0])
    last = yaw[walking[:, 0] >= walking[-1, 0] - 2.0]
    c, s = math.cos(psi0), math.sin(psi0)
    dx, dy = float(walking[-1, 1] - walking[0, 1]), float(walking[-1, 2] - walking[0, 2])
    along, across = c * dx + s * dy, c * dy - s * dx
    return {"heading_max_abs_change_deg": math.degrees(float(np.max(np.abs(yaw - yaw[0])))),
            "lateral_drift_m_per_m": across / along if along > 0.0 else math.nan,
            "heading_drift_deg": math.degrees(float(np.mean(last)) - psi0),
            "target_heading_change_deg": 3.0}
