"""The steering scenarios' plans: velocity commands from the HLC's estimate, segment by segment.

A pilot gives the gait its command each period (`hlc.behaviours.GaitBehaviour`, through the
limiter of `hlc.command`; teleop's, `hlc.teleop.TeleopPilot`, only when one has arrived) from
the time since the gait started and the body estimate — the
HLC's own belief, never the plant's truth: x, y from leg odometry, the heading from the feet
or, with `robot.gyro.enabled`, from the rate gyro (`hlc.posture.heading`).

- `Cruise`: one command for ever (the `walk`: straight ahead; its heading held by the posture
  target, `hlc.posture.moving_target`).
- `Mission`: segments in order, each starting from the goal pose the one before reached (not
  from the estimate then: the errors of one segment are the next one's to correct, so a
  square's corners are the square's, not wherever the robot happened to stop):
  - `Turn(angle)`: turn in place to the goal heading + angle: yaw rate = heading gain x the
    heading error, at most `turn_rate_rad_s`; done within `heading_tolerance_rad`;
  - `Straight(distance)`: walk to the point `distance` ahead along the goal heading: forward
    at `walk_speed_m_s` (slowing as position gain x the distance left), sideways back onto the
    line (position gain x the cross-track error), the heading held (as in a turn); done within
    `position_tolerance_m` of the point's along-track distance;
  - `Hold(seconds)`: zero command (the gait stops and stands).
  After the last segment the mission holds still.

`hlc.steer` (config) holds the gains and tolerances. Pure and deterministic; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from config.schema import SteerConfig
from hlc.command import STOP, VelocityCommand
from hlc.posture.estimate import BodyEstimate
from hlc.posture.virtual_model import wrap


class Pilot(Protocol):
    @property
    def segment(self) -> str:
        """What it is doing, for the log and the judges."""
        ...

    def command(self, t: float, est: BodyEstimate) -> VelocityCommand | None:
        """The command at `t` (s since the gait started) for the estimate `est`; None: nothing
        new this period (teleop between arrivals: the limiter keeps the last one until its
        timeout). A plan (`Cruise`, `Mission`) always has one."""
        ...


class Cruise:
    """One command, always."""

    segment = "cruise"

    def __init__(self, command: VelocityCommand) -> None:
        self.cruise = command

    def command(self, t: float, est: BodyEstimate) -> VelocityCommand:
        return self.cruise


@dataclass(frozen=True)
class Pose:
    """A goal pose in the estimate's frame (reference foothold frame): m, m, rad."""

    x: float
    y: float
    heading: float


@dataclass(frozen=True)
class Turn:
    angle_rad: float

    @property
    def name(self) -> str:
        return f"turn {math.degrees(self.angle_rad):+.0f}"

    def goal(self, start: Pose) -> Pose:
        return Pose(start.x, start.y, start.heading + self.angle_rad)


@dataclass(frozen=True)
class Straight:
    distance_m: float

    @property
    def name(self) -> str:
        return f"straight {self.distance_m:g} m"

    def goal(self, start: Pose) -> Pose:
        return Pose(start.x + self.distance_m * math.cos(start.heading),
                    start.y + self.distance_m * math.sin(start.heading), start.heading)


@dataclass(frozen=True)
class Hold:
    seconds: float

    @property
    def name(self) -> str:
        return "hold"

    def goal(self, start: Pose) -> Pose:
        return start


Segment = Turn | Straight | Hold


def _limit(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


class Mission:
    """Segments in order (module doc). `index`: the segment running (len(segments): done)."""

    def __init__(self, steer: SteerConfig, segments: tuple[Segment, ...]) -> None:
        self.steer = steer
        self.segments = segments
        self.index = 0
        self.start: Pose | None = None  # the running segment's start goal
        self._since: float | None = None  # when the running segment started (s)
        self.ended_at: list[float] = []  # when each segment ended (s since the gait started)

    @property
    def segment(self) -> str:
        return self.segments[self.index].name if self.index < len(self.segments) else "done"

    def command(self, t: float, est: BodyEstimate) -> VelocityCommand:
        if self.start is None:
            self.start = Pose(est.x, est.y, est.yaw)
        while self.index < len(self.segments):
            seg = self.segments[self.index]
            if self._since is None:
                self._since = t
            command, done = self._drive(seg, self.start, t - self._since, est)
            if not done:
                return command
            self.start = seg.goal(self.start)
            self.index += 1
            self._since = None
            self.ended_at.append(t)
        return STOP

    def _heading_rate(self, heading: float, est: BodyEstimate) -> float:
        k = self.steer
        return _limit(k.heading_gain_per_s * wrap(heading - est.yaw), k.turn_rate_rad_s)

    def _drive(self, seg: Segment, start: Pose, elapsed: float,
               est: BodyEstimate) -> tuple[VelocityCommand, bool]:
        k = self.steer
        goal = seg.goal(start)
        if isinstance(seg, Hold):
            return STOP, elapsed >= seg.seconds
        if isinstance(seg, Turn):
            done = abs(wrap(goal.heading - est.yaw)) <= k.heading_tolerance_rad
            return VelocityCommand(yaw_rate=self._heading_rate(goal.heading, est)), done
        c, s = math.cos(goal.heading), math.sin(goal.heading)
        ex, ey = goal.x - est.x, goal.y - est.y
        left = c * ex + s * ey  # along the line to the goal
        off = -s * ex + c * ey  # the goal's side of the body: + to the left of the line
        if left <= k.position_tolerance_m:
            return STOP, True
        along = min(k.walk_speed_m_s, k.position_gain_per_s * left)
        across = _limit(k.position_gain_per_s * off, k.walk_speed_m_s)
        # the line's frame -> the body's (by the estimate's heading's difference from it)
        d = est.yaw - goal.heading
        cd, sd = math.cos(d), math.sin(d)
        return VelocityCommand(cd * along + sd * across, -sd * along + cd * across,
                               self._heading_rate(goal.heading, est)), False


QUARTER = math.pi / 2.0


def turn_plan(steer: SteerConfig) -> tuple[Segment, ...]:
    """`turn`: +90 deg in place, settle, -90 deg, settle."""
    return (Turn(QUARTER), Hold(steer.settle_s), Turn(-QUARTER), Hold(steer.settle_s))


SQUARE_SIDE_M = 1.0


def square_plan(steer: SteerConfig) -> tuple[Segment, ...]:
    """`square`: four times a 1 m side and a +90 deg turn (settling after each turn)."""
    return (Straight(SQUARE_SIDE_M), Turn(QUARTER), Hold(steer.settle_s)) * 4


def terrain_plan(steer: SteerConfig, distance_m: float) -> tuple[Segment, ...]:
    """`terrain`: straight ahead `distance_m` (past the last step), then settle."""
    return (Straight(distance_m), Hold(steer.settle_s))
