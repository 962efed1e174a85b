"""What the robot is asked to do, period by period: stand up, push-ups, air-walk, walk.

A behaviour is a deterministic function of time (and, for walking, of the body estimate): at
each HLC period it returns a `Plan` — the posture target of the virtual model (seed 3.3),
which legs are in stance for the force distribution (3.4), every foot's body-frame set-point
for the inverse kinematics, and whether the posture controller's foot forces go to the LLC at
all (not when air-walking: a suspended robot has no ground to push on). `hlc.controller`
turns a plan into FOOT_FORCES and JOINT_SETPOINTS. No I/O, no clock: `t` is the time since
the behaviour started (s).

Foot set-points of a stance leg are where that foot is with the body at its target pose:
the reference foothold (the standing pose's foot, `hlc.posture.estimate.reference_footholds`)
at `-height` below the shoulders. The joints' springs hold that posture; the foot forces carry
the load and correct the pose (seed 4.1: "the posture controller commands forces, the joint
controllers stiffness about the set-points").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from config.schema import GaitConfig
from hlc.gait.cruse import CruseNetwork, LegCommand
from hlc.gait.trajectory import StepFrame, foot_position
from hlc.posture.estimate import BodyEstimate
from hlc.posture.virtual_model import Target

Array = npt.NDArray[np.float64]
LEGS = 6
ALL_STANCE = (True,) * LEGS


@dataclass(frozen=True)
class Plan:
    target: Target
    stance: tuple[bool, ...]
    feet: Array = field(repr=False)  # (legs, 3) body-frame foot set-points, m
    posture: bool  # send the posture controller's foot forces
    phase: str  # for the log and the status line


def standing_feet(reference_xy: Array, height: float) -> Array:
    feet = np.empty((len(reference_xy), 3))
    feet[:, :2] = reference_xy
    feet[:, 2] = -height
    return feet


def smooth_ramp(t: float, duration: float) -> float:
    """0 -> 1 over `duration` with zero slope at both ends (cosine)."""
    if duration <= 0.0 or t >= duration:
        return 1.0
    if t <= 0.0:
        return 0.0
    return 0.5 - 0.5 * math.cos(math.pi * t / duration)


class StandBehaviour:
    """Stand up from rest and hold: the target height rises from where the body starts (the
    first estimate) to `height` over `rise_s`, then holds."""

    name = "stand"
    walks = False  # the feet stay on their footholds

    def __init__(self, reference_xy: Array, height: float = 0.20, rise_s: float = 1.5) -> None:
        self.reference_xy = np.asarray(reference_xy, dtype=np.float64)
        self.height = height
        self.rise_s = rise_s
        self.start_height: float | None = None

    def target_height(self, t: float) -> float:
        start = self.height if self.start_height is None else self.start_height
        return start + (self.height - start) * smooth_ramp(t, self.rise_s)

    def plan(self, t: float, est: BodyEstimate) -> Plan:
        if self.start_height is None:
            known = math.isfinite(est.height)
            self.start_height = min(max(est.height, 0.05), self.height) if known else self.height
        h = self.target_height(t)
        return Plan(Target(height=h), ALL_STANCE, standing_feet(self.reference_xy, h), True,
                    "rising" if t < self.rise_s else "standing")


class PushupBehaviour(StandBehaviour):
    """Stand, then `count` push-ups: the target height dips by `depth_m` and back (a cosine
    of `period_s`), starting `settle_s` after the rise."""

    name = "payload"

    def __init__(self, reference_xy: Array, height: float = 0.20, rise_s: float = 1.5,
                 settle_s: float = 1.5, depth_m: float = 0.035, period_s: float = 3.0,
                 count: int = 5) -> None:
        super().__init__(reference_xy, height, rise_s)
        self.start_s = rise_s + settle_s
        self.depth_m, self.period_s, self.count = depth_m, period_s, count

    @property
    def end_s(self) -> float:
        return self.start_s + self.count * self.period_s

    def target_height(self, t: float) -> float:
        if self.start_s <= t < self.end_s:
            phase = (t - self.start_s) / self.period_s
            return self.height - 0.5 * self.depth_m * (1.0 - math.cos(2.0 * math.pi * phase))
        return super().target_height(t)

    def plan(self, t: float, est: BodyEstimate) -> Plan:
        plan = super().plan(t, est)
        if self.start_s <= t < self.end_s:
            return replace(plan, phase=f"push-up {int((t - self.start_s) / self.period_s) + 1}/{self.count}")
        return plan


class GaitBehaviour:
    """The Cruse network's step cycles through the foot trajectories of `hlc.gait.trajectory`,
    each leg stepping on a line through its reference foothold at `height` below the
    shoulders, the body moving at `speed_m_s` relative to the stance feet (after `start_s`
    of standing). `posture=False`: air-walking, positions only. The posture target runs
    ahead at the same speed (the seed's "dog-track bunny"), from where the body was when the
    gait started; the estimate tracks the footholds (`walks`)."""

    walks = True

    def __init__(self, reference_xy: Array, gait: GaitConfig, speed_m_s: float, *, height: float = 0.20,
                 posture: bool, start_s: float = 0.0, rise_s: float = 0.0, name: str = "walk",
                 positions: tuple[float, ...] | None = None, lead_m: float = 0.02,
                 heading_rad: float = 0.0) -> None:
        self.name = name
        # the heading the posture target holds (reference foothold frame; 0: the one the robot
        # started with); a value, so a commanded heading or yaw rate can move it
        self.heading_rad = heading_rad
        self.reference_xy = np.asarray(reference_xy, dtype=np.float64)
        self.gait = gait
        self.speed = speed_m_s
        self.height = height
        self.posture = posture
        self.start_s = start_s
        self.stand = StandBehaviour(reference_xy, height, rise_s)
        # every foot starts at its stance line's centre, where standing put it; the mechanisms
        # sort out the order (the lowest index first on a tie, then mechanism 1 holds its
        # neighbours down)
        self.network = CruseNetwork(gait, positions=positions or (0.5,) * LEGS)
        self.frames = [StepFrame((float(x), float(y), -height), gait.stance_length_m, gait.lift_height_m)
                       for x, y in self.reference_xy]
        self.commands: tuple[LegCommand, ...] = self.network.commands()
        self._t = -math.inf
        self.distance_m = 0.0  # stance travel commanded so far
        self._x0: tuple[float, float] | None = None
        self.lead_m = lead_m

    def feet(self) -> Array:
        """(legs, 3) foot set-points: `foot_target`'s positions (`foot_position`, the same bits)."""
        duration = self.gait.swing_duration_s
        return np.array([foot_position(f, c, duration)
                         for f, c in zip(self.frames, self.commands, strict=True)])

    def plan(self, t: float, est: BodyEstimate) -> Plan:
        if t < self.start_s:
            return replace(self.stand.plan(t, est), posture=self.posture)
        dt = t - self._t if self._t >= self.start_s else 0.0
        self._t = t
        if dt > 0.0:
            self.commands = self.network.step(dt, self.speed)
            self.distance_m += self.speed * dt
        stance = tuple(not c.swing for c in self.commands)
        if self._x0 is None:
            self._x0 = (est.x, est.y)
        # the bunny runs at most `lead_m` ahead of the body: a body held back (a slipping foot,
        # a stall) must not wind up the fore-aft spring into forces the feet cannot hold
        ahead = min(max(self._x0[0] + self.distance_m - est.x, -self.lead_m), self.lead_m)
        target = Target(x=est.x + ahead, y=self._x0[1], height=self.height, yaw=self.heading_rad,
                        vx=self.speed)
        return Plan(target, stance, self.feet(), self.posture, "walking" if self.posture else "air-walking")
