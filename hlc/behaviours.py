"""What the robot is asked to do, period by period: stand up, push-ups, air-walk, walk, steer.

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

from config.schema import CommandConfig, GaitConfig
from hlc.command import STOP, CommandLimiter, VelocityCommand
from hlc.gait.cruse import CruseNetwork, LegCommand
from hlc.gait.steering import strides_for, through
from hlc.gait.trajectory import arc_point, foot_position, swing_between
from hlc.missions import Cruise, Pilot
from hlc.posture.estimate import BodyEstimate
from hlc.posture.moving_target import MovingTarget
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


@dataclass(frozen=True)
class Senses:
    """What the HLC measured this period, for a behaviour that reacts to it: each foot's centre
    where the pots put it (body frame, forward kinematics) and whether its strain gages feel it
    loaded (`hlc.posture.foot_loads`, from `hlc.gait.touchdown_force_n` on)."""

    feet: Array = field(repr=False)  # (legs, 3)
    loaded: tuple[bool, ...]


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

    def plan(self, t: float, est: BodyEstimate, senses: Senses | None = None) -> Plan:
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

    def plan(self, t: float, est: BodyEstimate, senses: Senses | None = None) -> Plan:
        plan = super().plan(t, est)
        if self.start_s <= t < self.end_s:
            return replace(plan, phase=f"push-up {int((t - self.start_s) / self.period_s) + 1}/{self.count}")
        return plan


class GaitBehaviour:
    """The Cruse network's step cycles through the foot trajectories of `hlc.gait.trajectory`,
    the legs stepping on the strides of a velocity command (`hlc.gait.steering`: each foot's
    stance stroke the body's motion at that foot, v + omega x r, the AEP placed along it), at
    `height` below the shoulders, after `start_s` of standing. The command comes from `pilot`
    (`hlc.missions`: a scenario's plan, from the time since the gait started and the estimate)
    through the limiter (`hlc.command`: clamped, refused, ramped; `limits`); without a pilot it
    is `speed_m_s` straight ahead, and the gait starts stepping at it (the limiter starts
    there: the `walk` and `airwalk` scenarios step from their first period at their speed, as
    they did before commands were ramped). `posture=False`: air-walking, positions only. The
    posture target runs ahead on the command (`hlc.posture.moving_target`, the seed's "dog-track
    bunny"), from where the body was when the gait started; the estimate tracks the footholds
    (`walks`)."""

    walks = True

    def __init__(self, reference_xy: Array, gait: GaitConfig, speed_m_s: float, *, height: float = 0.20,
                 posture: bool, start_s: float = 0.0, rise_s: float = 0.0, name: str = "walk",
                 positions: tuple[float, ...] | None = None, lead_m: float = 0.02,
                 heading_rad: float = 0.0, pilot: Pilot | None = None,
                 limits: CommandConfig | None = None) -> None:
        self.name = name
        self.reference_xy = np.asarray(reference_xy, dtype=np.float64)
        self.gait = gait
        self.height = height
        self.posture = posture
        self.start_s = start_s
        self.stand = StandBehaviour(reference_xy, height, rise_s)
        # every foot starts at its stance line's centre, where standing put it; the mechanisms
        # sort out the order (the lowest index first on a tie, then mechanism 1 holds its
        # neighbours down)
        self.network = CruseNetwork(gait, positions=positions or (0.5,) * LEGS)
        self.centres = tuple((float(x), float(y), -height) for x, y in self.reference_xy)
        cruise = VelocityCommand(speed_m_s)
        self.pilot: Pilot = pilot if pilot is not None else Cruise(cruise)
        footholds = [(x, y) for x, y, _ in self.centres]
        self.limiter = CommandLimiter(limits if limits is not None else CommandConfig(), footholds,
                                      initial=cruise if pilot is None else STOP)
        self.command = self.limiter.current
        self.strides = strides_for(self.command, self.centres, gait, self.limiter.limits)
        # each leg's frame: its stance stroke, or (swinging) the one it lifted off from
        self.frames = list(self.strides.frames)
        self._liftoff_points: list[tuple[float, float, float]] = [f.centre for f in self.frames]
        self._last_feet: list[list[float]] = [list(f.centre) for f in self.frames]
        self.commands: tuple[LegCommand, ...] = self.network.commands()
        self._t = -math.inf
        self.target = MovingTarget(heading_rad, lead_m)

    @property
    def lead_m(self) -> float:
        return self.target.lead_m

    def feet(self) -> Array:
        """(legs, 3) foot set-points: a stance foot on its frame; a swinging one along its
        lift-off frame's own swing while the command has not changed since it lifted off
        (`foot_position`: a walk's, bit for bit), else from where it lifted off to the
        command's AEP."""
        duration = self.gait.swing_duration_s
        nominal = self.strides.frames
        feet = []
        for i, (frame, c) in enumerate(zip(self.frames, self.commands, strict=True)):
            if not c.swing or frame is nominal[i]:
                feet.append(foot_position(frame, c, duration))
            else:
                feet.append(swing_between(self._liftoff_points[i], self.strides.aep(i), frame.up,
                                          frame.lift_height_m, c.swing_progress))
        return np.array(feet)

    def _follow(self, command: VelocityCommand) -> None:
        """A new command: its strides, and every stance leg re-anchored where its foot is."""
        before = self.commands
        self.strides = strides_for(command, self.centres, self.gait, self.limiter.limits, self.strides)
        for i, c in enumerate(before):
            if not c.swing:
                frame = self.frames[i]
                self.frames[i] = through(arc_point(frame, c.position), c.position, self.strides, frame)
        self.command = command

    def touchdowns(self, senses: Senses | None) -> list[bool] | None:
        """Which swinging feet have met the ground: loaded, with last period's set-point at most
        `touchdown_margin_m` above the foot (it was being lowered onto what it met; a foot
        dragged or stubbed on the way up or across has its set-point well above it). None
        without senses: the swings end on time. (`CruseNetwork.step` takes a report only past
        `EARLY_TOUCHDOWN` of the swing.)"""
        if senses is None:
            return None
        margin = self.gait.touchdown_margin_m
        feet = senses.feet
        return [c.swing and senses.loaded[i] and self._last_feet[i][2] <= float(feet[i, 2]) + margin
                for i, c in enumerate(self.commands)]

    def _step_legs(self, dt: float, senses: Senses | None) -> None:
        before = self.commands
        self.commands = self.network.step(dt, self.strides.stance_speed, self.touchdowns(senses))
        for i, (was, now) in enumerate(zip(before, self.commands, strict=True)):
            if now.swing and not was.swing:  # lift-off: remember where, on the frame it left
                self._liftoff_points[i] = arc_point(self.frames[i], now.liftoff)
            elif was.swing and not now.swing:  # touch-down
                nominal = self.strides.frames[i]
                if now.position == 1.0:  # on time: at the command's AEP, on its stroke
                    self.frames[i] = nominal
                else:  # early (the foot met the ground): along where the set-point was, at the
                    # height the foot landed at (a step's top, not the stance line below it)
                    x, y, z = self._last_feet[i]
                    if senses is not None:
                        z = float(senses.feet[i, 2])
                    self.frames[i] = through((x, y, z), now.position, self.strides, nominal)

    def plan(self, t: float, est: BodyEstimate, senses: Senses | None = None) -> Plan:
        if t < self.start_s:
            return replace(self.stand.plan(t, est), posture=self.posture)
        dt = t - self._t if self._t >= self.start_s else 0.0
        self._t = t
        asked = self.pilot.command(t - self.start_s, est)
        if asked is not None:  # nothing new (teleop between arrivals): the limiter's timeout rules
            self.limiter.submit(asked, t)
        command = self.limiter.output(t)
        changed = command != self.command
        if changed:
            self._follow(command)
        if dt > 0.0:
            self._step_legs(dt, senses)
        stance = tuple(not c.swing for c in self.commands)
        target = self.target.step(command, changed, dt, est, self.height)
        feet = self.feet()
        self._last_feet = feet.tolist()
        return Plan(target, stance, feet, self.posture, "walking" if self.posture else "air-walking")

    def log_fields(self) -> dict[str, object]:
        """For the log (a plan's, not a cruise's: the walk's log is as it was): the pilot's
        segment and the command the gait follows."""
        if isinstance(self.pilot, Cruise):
            return {}
        c = self.command
        return {"segment": self.pilot.segment, "command": [c.vx, c.vy, c.yaw_rate], **self.limiter.summary()}
