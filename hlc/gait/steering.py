"""Where each leg steps for a velocity command: the strides of a steered gait.

A stance foot stays where it is on the ground while the body moves, so in the body frame it
moves at minus the body's velocity at that foot, -(v + omega x r). Each leg's stroke for a
command (`hlc.command.VelocityCommand`) is therefore the path a ground point takes through
the body frame, through the leg's foothold (its stroke's centre, s = 0.5): a line along v for a
straight command, an arc about the body's instantaneous centre of rotation for a turn — the
same formula, `hlc.gait.trajectory`'s arc frame, with `turn` = yaw rate / step rate. Turning in
place and walking a curve are the same strokes with another command.

Every leg steps at the one rate of the Cruse network (`hlc.gait.cruse`: it coordinates legs on
a shared normalised stroke), so each leg's stride is its own foot speed over that rate:

    u_i = |v + omega x c_i|,  u = max_i u_i  (c_i: leg i's foothold)
    f   = clip(u / full_stride_speed, min_stride_fraction, 1)    (the fastest leg's stride,
          over gait.stance_length_m)
    rate = u / (f L),   L_i = f L u_i / u,   forward_i = (v + omega x c_i) / u_i

— from `full_stride_speed_m_s` up the fastest leg takes full strides and steps faster; below it
the strides shorten (down to `min_stride_fraction`) so that a slow command, a heading
correction, still steps at a walking rhythm; below that the steps slow. The network is stepped
with the speed `u / f` (its rate times L). A zero command has no strides (L_i = 0): the legs in
the air land on their footholds and the gait stands.

What a change of command does to a leg (`hlc.behaviours.GaitBehaviour`): a stance leg is
re-anchored where its foot is (`through`): the new command's path through that point, from its
present s, so the foot's set-point does not jump and follows the body's new motion; a swinging
leg keeps going from where it lifted off to the new command's AEP (`swing_target`), which the
command moves smoothly (it is ramped, `hlc.command.CommandLimiter`).

Pure functions of their arguments; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from config.schema import CommandConfig, GaitConfig
from hlc.command import VelocityCommand
from hlc.gait.trajectory import StepFrame, arc_point

Point = tuple[float, float, float]
STRAIGHT_AHEAD: Point = (1.0, 0.0, 0.0)


@dataclass(frozen=True)
class Strides:
    """The gait's strokes for one command: each leg's nominal frame (centred on its foothold),
    the speed the Cruse network is stepped with and its rate (normalised units per second)."""

    command: VelocityCommand
    frames: tuple[StepFrame, ...]
    stance_speed: float  # m/s: the network's `stance_speed` (rate x gait.stance_length_m)
    rate: float  # 1/s

    def aep(self, leg: int) -> Point:
        """Where leg `leg`'s swing lands under this command: its stroke's s = 1."""
        return arc_point(self.frames[leg], 1.0)


def _direction(ux: float, uy: float, speed: float, fallback: Point) -> Point:
    return (ux / speed, uy / speed, 0.0) if speed > 0.0 else fallback


def strides_for(command: VelocityCommand, centres: Sequence[Point], gait: GaitConfig, limits: CommandConfig,
                previous: Strides | None = None) -> Strides:
    """The strides of `command` (module doc) for footholds `centres` (body frame, the stance
    height in z). A leg with no speed keeps its previous direction (straight ahead at first)."""
    velocities = [command.foot_velocity(x, y) for x, y, _ in centres]
    speeds = [math.hypot(ux, uy) for ux, uy in velocities]
    fastest = max(speeds)
    length = gait.stance_length_m
    if fastest > 0.0:
        fraction = min(max(fastest / limits.full_stride_speed_m_s, limits.min_stride_fraction), 1.0)
        stance_speed = fastest / fraction
    else:
        fraction, stance_speed = 0.0, 0.0
    rate = stance_speed / length
    turn = command.yaw_rate / rate if rate > 0.0 else 0.0
    frames = []
    for i, ((x, y, z), (ux, uy), speed) in enumerate(zip(centres, velocities, speeds, strict=True)):
        before = previous.frames[i].forward if previous is not None else STRAIGHT_AHEAD
        stride = length * fraction * (speed / fastest) if fastest > 0.0 else 0.0
        frames.append(StepFrame((x, y, z), stride, gait.lift_height_m,
                                forward=_direction(ux, uy, speed, before), turn=turn))
    return Strides(command, tuple(frames), stance_speed, rate)


def through(point: Point, s: float, strides: Strides, before: StepFrame) -> StepFrame:
    """A stance foot's frame under `strides`' command from where it is (`point`, at normalised
    position `s`): the path of the ground point under it, anchored there (`before`: the frame
    it had, for its direction when the command leaves it no motion)."""
    command = strides.command
    ux, uy = command.foot_velocity(point[0], point[1])
    speed = math.hypot(ux, uy)
    rate = strides.rate
    stride = speed / rate if rate > 0.0 else 0.0
    return StepFrame(point, stride, before.lift_height_m, forward=_direction(ux, uy, speed, before.forward),
                     up=before.up, turn=command.yaw_rate / rate if rate > 0.0 else 0.0, anchor=s)
