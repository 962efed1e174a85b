"""The steering scenarios' figures (`turn`, `square`, `terrain`, and `teleop`'s), on the plant's truth.

Each judge is a `hlc.figures.Judge` that also notes, every period, which segment of its plan
(`hlc.missions.Mission`) the HLC is in — the plan runs on the HLC's estimate, the judge reads
the truth, so what it reports is what the robot did, not what it believed. Headings are the
truth's yaw, unwrapped, against the mean yaw over the second of standing before the gait
began (the plan's headings are relative to where the robot faced then).

- turn: per turn, its error — the mean heading over the last 0.5 s of the settling after it,
  less the plan's goal heading (target |error| <= 5 deg); its time, and that time per 90 deg;
  the body's largest displacement (x, y) from where it stood when the turn began, over the
  turn and its settling. A turn is judged once its settling ended within the run.
- square: the gap between where the body stood before the first side and where it stands at
  the end (the mean over the last 0.5 s of the final settling; target <= 0.10 m); each
  corner's error, as a turn's; each side's length.
- terrain: every step of `sim.terrain_steps` crossed (the rear feet past its edge: the body's
  x at least the edge plus the rear footholds' distance behind the body's centre); the lowest
  height of the body above the ground under it; the largest |roll| and |pitch|.

- teleop: the commanded yaw rate (the limiter's output, what the gait followed) against the
  truth's, over each stretch of the gait in which the command was steady (unchanged for at least
  FOLLOW_S + MEASURE_S): the truth's yaw rate is the slope of a straight line fitted to its
  unwrapped yaw against the plant's time, from FOLLOW_S into the stretch (the gait re-strides at
  the next touch-downs, the body catches up) to its end. A stretch turning (|commanded| >=
  TURNING_RAD_S) is right when the measured rate has the commanded sign and is within
  YAW_RATE_TOLERANCE of it (relative); one not turning when |measured| <= STILL_RAD_S. A
  re-entry (a lost session, a sensor fault: the scenario stands up again with a new gait) ends
  a stretch. Also the heading's change over the gait, the commands taken, the re-entries, and
  for each lapse of the velocity command's timeout how long after the last command taken it
  came (the 0.5 s rule).

`fell` is every scenario's rule (`hlc.figures.fell_from`), the terrain's with the height taken
above the ground under the body. `success`, over the part of the plan the run reached, and
no fall:
- turn: every judged turn within 5 deg;
- square: with the plan done, the gap within 0.10 m (before that, not falling is the success);
- terrain: with the plan done, every step crossed (before that, not falling);
- teleop: every judged steady stretch right (none judged: not falling is the success).
"""

from __future__ import annotations

import itertools
import math
from array import array
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from hal import Hal
from hlc.figures import MAX, MIN, NONE, VERDICTS, Array, Judge, PlantTruth, fell_from
from hlc.missions import Hold, Mission, Straight, Turn
from hlc.posture.estimate import reference_footholds
from hlc.posture_scenarios import PostureScenario, TeleopScenario
from kinematics.legs import LegKinematics

SETTLED_S = 0.5  # a settling's last this long: where a turn (or the square) ended
TURN_ERROR_DEG = 5.0
SQUARE_GAP_M = 0.10
BEFORE = -1  # the segment index of a row before the gait began
Segments = npt.NDArray[np.int32]


class SteerJudge(Judge):
    """A judge that knows its plan's segment at every row."""

    def __init__(self, scenario: PostureScenario, periods: int = 0) -> None:
        super().__init__(scenario, periods)
        self._segment = array("i")

    @property
    def mission(self) -> Mission:
        pilot = self.scenario.behaviour.pilot  # type: ignore[attr-defined]
        assert isinstance(pilot, Mission), "a steering scenario's behaviour runs a Mission"
        return pilot

    def observe(self, period: int, hal: Hal | PlantTruth) -> None:
        super().observe(period, hal)
        started = self.mission.start is not None
        self._segment.append(self.mission.index if started else BEFORE)

    def risen_s(self) -> float:
        return float(self.scenario.behaviour.stand.rise_s) + 0.5  # type: ignore[attr-defined]

    def segmented(self) -> tuple[Array, npt.NDArray[np.int32]]:
        """(the judged rows, each one's segment index)."""
        a = self.rows.array()
        keep = np.isfinite(a[:, 0])
        return a[keep], np.frombuffer(self._segment, dtype=np.int32)[: len(a)][keep]

    def headings(self, a: Array, seg: Segments) -> tuple[Array, float]:
        """The truth's yaw, unwrapped, and the heading the plan's 0 is (the second before)."""
        yaw = np.unwrap(a[:, 6]) if len(a) else a[:, 6]
        before = yaw[seg == BEFORE]
        t_before = a[seg == BEFORE, 0]
        standing = before[t_before >= t_before[-1] - 1.0] if len(before) else yaw[:1]
        return yaw, float(np.mean(standing)) if len(standing) else 0.0

    def settled(self, a: Array, seg: Segments, index: int) -> Array | None:
        """The last SETTLED_S of segment `index` (a Hold), if the run saw it end."""
        if not self._ended(seg, index):
            return None
        rows = a[seg == index]
        return rows[rows[:, 0] >= rows[-1, 0] - SETTLED_S] if len(rows) else None

    def _ended(self, seg: Segments, index: int) -> bool:
        return bool(len(seg)) and int(seg.max()) > index

    def turns(self, a: Array, seg: Segments) -> list[dict[str, Any]]:
        """Each turn whose settling ended within the run (module doc)."""
        yaw, psi0 = self.headings(a, seg)
        segments = self.mission.segments
        goal = 0.0
        out = []
        for i, s in enumerate(segments):
            if not isinstance(s, Turn):
                continue
            goal += s.angle_rad
            hold = i + 1 if i + 1 < len(segments) and isinstance(segments[i + 1], Hold) else i
            end = self.settled(a, seg, hold)
            turning = seg == i
            if end is None or not turning.any():
                break
            window = (seg == i) | (seg == hold)
            settled_yaw = yaw[(seg == hold) & (a[:, 0] >= end[0, 0])]
            error = math.degrees(float(np.mean(settled_yaw)) - psi0 - goal)
            start = a[turning][0]
            moved = np.hypot(a[window, 1] - start[1], a[window, 2] - start[2])
            seconds = float(a[turning][-1, 0] - start[0])
            out.append({"turn_deg": math.degrees(s.angle_rad), "error_deg": error, "turn_s": seconds,
                        "s_per_90_deg": seconds * 90.0 / abs(math.degrees(s.angle_rad)),
                        "displacement_max_m": float(moved.max())})
        return out


class TurnJudge(SteerJudge):
    FIGURES: ClassVar[dict[str, str]] = {
        "turns": NONE, "turns_judged": NONE, "turn_error_max_abs_deg": MAX, "s_per_90_deg_max": MAX,
        "displacement_max_m": MAX, "target_turn_error_deg": NONE, **VERDICTS}
    PRIMARY: ClassVar[str] = "turn_error_max_abs_deg"

    def figures(self) -> dict[str, Any]:
        a, seg = self.segmented()
        fell = self.fell()
        turns = self.turns(a, seg) if len(a) else []
        planned = sum(isinstance(s, Turn) for s in self.mission.segments)
        worst = max((abs(t["error_deg"]) for t in turns), default=None)
        held = all(abs(t["error_deg"]) <= TURN_ERROR_DEG for t in turns)
        out: dict[str, Any] = {
            "turns": turns, "turns_judged": len(turns), "turn_error_max_abs_deg": worst,
            "s_per_90_deg_max": max((t["s_per_90_deg"] for t in turns), default=None),
            "displacement_max_m": max((t["displacement_max_m"] for t in turns), default=None),
            "target_turn_error_deg": TURN_ERROR_DEG, "fell": fell, "success": held and not fell}
        if fell or len(turns) == planned:
            out["reached"] = not fell and held
        else:
            out["reached"] = None
            out["why"] = f"not judged: {len(turns)} of {planned} turns settled within the run"
        return out


class SquareJudge(SteerJudge):
    FIGURES: ClassVar[dict[str, str]] = {
        "gap_m": MAX, "target_gap_m": NONE, "corners": NONE, "corner_error_max_abs_deg": MAX,
        "sides_m": NONE, "done": NONE, **VERDICTS}
    PRIMARY: ClassVar[str] = "gap_m"

    def figures(self) -> dict[str, Any]:
        a, seg = self.segmented()
        fell = self.fell()
        corners = self.turns(a, seg) if len(a) else []
        segments = self.mission.segments
        sides = []
        for i, s in enumerate(segments):
            rows = a[seg == i]
            if isinstance(s, Straight) and self._ended(seg, i) and len(rows):
                sides.append(float(np.hypot(rows[-1, 1] - rows[0, 1], rows[-1, 2] - rows[0, 2])))
        done = self.mission.index >= len(segments)
        end = self.settled(a, seg, len(segments) - 1) if done else None
        gap = None
        if end is not None and len(end):
            start = a[seg == BEFORE]
            start = start[start[:, 0] >= start[-1, 0] - 1.0]
            dx, dy = end[:, 1].mean() - start[:, 1].mean(), end[:, 2].mean() - start[:, 2].mean()
            gap = float(np.hypot(dx, dy))
        out: dict[str, Any] = {
            "gap_m": gap, "target_gap_m": SQUARE_GAP_M, "corners": corners,
            "corner_error_max_abs_deg": max((abs(c["error_deg"]) for c in corners), default=None),
            "sides_m": sides, "done": done, "fell": fell,
            "success": not fell and (gap is None or gap <= SQUARE_GAP_M)}
        if fell or gap is not None:
            out["reached"] = not fell and gap is not None and gap <= SQUARE_GAP_M
        else:
            out["reached"] = None
            out["why"] = "not judged: the square was not finished within the run"
        return out


class TerrainJudge(SteerJudge):
    FIGURES: ClassVar[dict[str, str]] = {
        "steps": NONE, "steps_crossed": MIN, "lowest_height_m": MIN, "max_abs_roll_deg": MAX,
        "max_abs_pitch_deg": MAX, "travel_m": MIN, "done": NONE, **VERDICTS}
    PRIMARY: ClassVar[str] = "lowest_height_m"

    def __init__(self, scenario: PostureScenario, periods: int = 0) -> None:
        super().__init__(scenario, periods)
        ref = reference_footholds(LegKinematics(scenario.cfg.robot))
        self.rear_m = -float(ref[:, 0].min())  # the rear feet behind the body's centre
        self.steps = tuple(scenario.cfg.sim.terrain_steps)

    def ground(self, x: Array) -> Array:
        """The terrain's height at each x (`sim.terrain_steps`: each step's height from its edge on)."""
        h = np.zeros_like(x)
        for edge, height in self.steps:
            h = np.where(x >= edge, height, h)
        return h

    def above_ground(self) -> Array:
        """The judged rows with z taken above the ground under the body."""
        a = self.array().copy()
        a[:, 3] -= self.ground(a[:, 1])
        return a

    def fell(self) -> bool:
        return fell_from(self.above_ground(), self.risen_s(), self.standing_m())

    def figures(self) -> dict[str, Any]:
        a = self.above_ground()
        fell = self.fell()
        up = a[a[:, 0] >= self.risen_s()]
        reached_x = float(a[:, 1].max()) if len(a) else math.nan
        steps = [{"x_m": x, "height_m": h, "crossed": bool(reached_x - self.rear_m >= x)}
                 for x, h in self.steps]
        crossed = sum(s["crossed"] for s in steps)
        done = self.mission.index >= len(self.mission.segments)
        every = crossed == len(steps)
        out: dict[str, Any] = {
            "steps": steps, "steps_crossed": crossed,
            "lowest_height_m": float(up[:, 3].min()) if len(up) else None,
            "max_abs_roll_deg": math.degrees(float(np.max(np.abs(a[:, 4])))) if len(a) else None,
            "max_abs_pitch_deg": math.degrees(float(np.max(np.abs(a[:, 5])))) if len(a) else None,
            "travel_m": float(a[-1, 1] - a[0, 1]) if len(a) else 0.0, "done": done, "fell": fell,
            "success": not fell and (every or not done)}
        if fell or done:
            out["reached"] = not fell and every
        else:
            out["reached"] = None
            out["why"] = (f"not judged: the plan had not walked past the last step ({crossed} of "
                          f"{len(steps)} crossed)")
        if not self.steps:
            out["why"] = "no sim.terrain_steps: nothing to cross"
        return out


FOLLOW_S = 1.0  # into a steady command: the body has picked it up (strides change at touch-downs)
MEASURE_S = 1.0  # the least of a steady stretch measured after FOLLOW_S (a stride cycle is ~1.5 s)
TURNING_RAD_S = 0.02  # a command turning slower than this is taken as not turning
YAW_RATE_TOLERANCE = 0.5  # measured within +-50 % of the commanded rate (relative)
STILL_RAD_S = 0.02  # not turning: |measured yaw rate| at most this (1.1 deg/s)
# the teleop judge's own columns, per row: the limiter's output (vx, vy, yaw rate), which
# behaviour (0, 1, ... : a re-entry after a lost session or a sensor fault builds a new one), the
# gait running (1) or standing (0), arrivals taken this period, the limiter's timeout in force (1)
_OUT_VX, _OUT_VY, _OUT_YAW, _BEHAVIOUR, _GAIT, _TAKEN, _TIMED_OUT = range(7)
_OWN = 7


class TeleopJudge(Judge):
    FIGURES: ClassVar[dict[str, str]] = {
        "steady": NONE, "steady_judged": NONE, "yaw_rate_ratio_min": MIN, "still_yaw_rate_max_abs_rad_s": MAX,
        "turned_deg": NONE, "commands_taken": NONE, "reentries": NONE, "command_timeouts": NONE,
        "timeout_after_last_s": MAX,
        "target_yaw_rate_tolerance": NONE, "target_still_rad_s": NONE, **VERDICTS}
    PRIMARY: ClassVar[str] = "yaw_rate_ratio_min"

    def __init__(self, scenario: PostureScenario, periods: int = 0) -> None:
        super().__init__(scenario, periods)
        assert isinstance(scenario, TeleopScenario), "the teleop judge judges the teleop scenario"
        self.teleop_scenario = scenario
        self._own = array("d")
        self._pilot: object = None
        self._behaviours = -1
        self._taken_before = 0

    def observe(self, period: int, hal: Hal | PlantTruth) -> None:
        super().observe(period, hal)
        gait = self.teleop_scenario.gait
        pilot = self.teleop_scenario.pilot
        if pilot is not self._pilot:  # a re-entry's behaviour: its pilot counts from 0
            self._pilot, self._taken_before = pilot, 0
            self._behaviours += 1
        taken, self._taken_before = pilot.taken - self._taken_before, pilot.taken
        last = self.scenario.controller.last
        walking = last is not None and last.t >= gait.start_s
        out = gait.limiter.current
        self._own.extend((out.vx, out.vy, out.yaw_rate, float(self._behaviours), float(walking),
                          float(taken), float(gait.limiter.timed_out)))

    def risen_s(self) -> float:
        return float(self.teleop_scenario.gait.stand.rise_s) + 0.5

    def own(self) -> tuple[Array, Array]:
        """(the judged rows, their own columns)."""
        a = self.rows.array()
        own = np.frombuffer(self._own, dtype=np.float64).reshape(-1, _OWN)[: len(a)]
        keep = np.isfinite(a[:, 0])
        return a[keep], own[keep]

    def figures(self) -> dict[str, Any]:
        a, own = self.own()
        fell = self.fell()
        walking = own[:, _GAIT] > 0.0
        a, own = a[walking], own[walking]
        stretches = (self._stretch(a[i:j], own[i]) for i, j in _steady(own[:, _OUT_VX:_BEHAVIOUR + 1]))
        judged = [s for s in stretches if s is not None]
        turning = [s for s in judged if abs(s["commanded_yaw_rate_rad_s"]) >= TURNING_RAD_S]
        still = [s for s in judged if abs(s["commanded_yaw_rate_rad_s"]) < TURNING_RAD_S]
        ratios = [s["measured_yaw_rate_rad_s"] / s["commanded_yaw_rate_rad_s"] for s in turning]
        right = all(abs(r - 1.0) <= YAW_RATE_TOLERANCE for r in ratios) and all(
            abs(s["measured_yaw_rate_rad_s"]) <= STILL_RAD_S for s in still)
        yaw = np.unwrap(a[:, 6]) if len(a) else a[:, 6]
        out: dict[str, Any] = {
            "steady": judged, "steady_judged": len(judged),
            "yaw_rate_ratio_min": min(ratios, default=None),
            "still_yaw_rate_max_abs_rad_s": max((abs(s["measured_yaw_rate_rad_s"]) for s in still),
                                                default=None),
            "turned_deg": math.degrees(float(yaw[-1] - yaw[0])) if len(yaw) else 0.0,
            "commands_taken": int(own[:, _TAKEN].sum()),
            "reentries": int(own[-1, _BEHAVIOUR]) if len(own) else 0,
            **self._timeouts(a, own),
            "target_yaw_rate_tolerance": YAW_RATE_TOLERANCE, "target_still_rad_s": STILL_RAD_S,
            "fell": fell, "success": not fell and right}
        if fell or judged:
            out["reached"] = not fell and right
        else:
            out["reached"] = None
            out["why"] = (f"not judged: no steady command for {FOLLOW_S + MEASURE_S:g} s while the gait ran")
        return out

    @staticmethod
    def _stretch(a: Array, command: Array) -> dict[str, Any] | None:
        """One steady stretch: its command, and the truth's yaw rate after FOLLOW_S (None: too
        short to judge, a ramp's period among them)."""
        t0, t_end = float(a[0, 0]), float(a[-1, 0])
        measured = a[a[:, 0] >= t0 + FOLLOW_S]
        if len(measured) < 2 or t_end - t0 < FOLLOW_S + MEASURE_S:
            return None
        tp = measured[:, 9]
        rate = float(np.polyfit(tp - tp[0], np.unwrap(measured[:, 6]), 1)[0])
        return {"start_s": t0, "seconds": t_end - t0, "commanded_vx_m_s": float(command[_OUT_VX]),
                "commanded_vy_m_s": float(command[_OUT_VY]),
                "commanded_yaw_rate_rad_s": float(command[_OUT_YAW]), "measured_yaw_rate_rad_s": rate}

    @staticmethod
    def _timeouts(a: Array, own: Array) -> dict[str, Any]:
        """Each lapse of the limiter's timeout, and how long after the last command taken it came."""
        lapsed = np.flatnonzero(np.diff(own[:, _TIMED_OUT], prepend=0.0) > 0.0)
        taken = np.flatnonzero(own[:, _TAKEN] > 0.0)
        after = [float(a[i, 0] - a[taken[taken < i][-1], 0]) for i in lapsed if (taken < i).any()]
        return {"command_timeouts": len(lapsed), "timeout_after_last_s": max(after, default=None)}


def _steady(command: Array) -> list[tuple[int, int]]:
    """[start, end) of each run of rows with the same command (and behaviour)."""
    if not len(command):
        return []
    edges = np.flatnonzero(np.any(np.diff(command, axis=0) != 0.0, axis=1)) + 1
    bounds = [0, *edges.tolist(), len(command)]
    return list(itertools.pairwise(bounds))


STEER_JUDGES: dict[str, type[Judge]] = {"turn": TurnJudge, "square": SquareJudge, "terrain": TerrainJudge,
                                        "teleop": TeleopJudge}
