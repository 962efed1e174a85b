"""Foot trajectories in a leg's body-frame foot space, from the coordinator's commands.

A leg's step lies on a straight line through `StepFrame.centre` along `StepFrame.forward`
(unit, +x of the body by default), the AEP `stance_length_m / 2` in front of the centre and
the nominal PEP as far behind it; normalised step positions are those of `hlc.gait.cruse`
(1 AEP, 0 nominal PEP).

* Stance: a straight line on the ground, ``p = centre + forward * (s - 0.5) * L`` with
  velocity ``forward * ds/dt * L`` (the coordinator's `velocity`).
* Swing: from the lift-off point to the AEP along the step axis with the minimum-jerk profile
  ``m(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (the same profile the coordinator's swing
  position follows), lifted along `up` by ``h * 64 tau^3 (1 - tau)^3`` — the apex ``h`` at
  mid-swing, zero height, vertical velocity and vertical acceleration at lift-off and at
  touch-down. [The profiles are this implementation's choice; the seed specifies none.]

Steering (`hlc.gait.steering`) bends the line into an arc: a frame with `turn` != 0 is the
path of a ground point seen from a body that turns `turn` rad per unit of s (the yaw rate over
the step rate) while it moves along `forward` at the centre — a circle about the body's
instantaneous centre of rotation, tangent to `forward` at the centre, ``L`` per unit of s there:

    p(s) = centre + sigma L (sinc(turn sigma) forward + cosc(turn sigma) up x forward),
    sigma = s - anchor,  sinc x = sin x / x,  cosc x = (1 - cos x) / x

(`turn` = 0 is the line, computed as the line). `anchor` is the position at which the foot is
at `centre` (0.5, the stroke's middle, unless a stance was re-anchored where the foot stood
when the command changed). An arc's swing goes straight (the chord) from the lift-off point to
the AEP, with the same profiles.

Positions in m, velocities in m/s, in the body frame; these are the set-points an IK consumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from hlc.gait.cruse import LegCommand, min_jerk

Vec = npt.NDArray[np.float64]


def _vec(values: tuple[float, float, float] | Vec) -> Vec:
    out = np.asarray(values, dtype=float).reshape(3)
    if not np.all(np.isfinite(out)):
        raise ValueError("vector components must be finite")
    return out


@dataclass(frozen=True)
class StepFrame:
    """Where one leg steps: the stance line's centre on the ground, its axis, its length (0: a
    foot that stays where it is), and for an arc its turn per unit of s and its anchor (module
    doc)."""

    centre: tuple[float, float, float]
    stance_length_m: float
    lift_height_m: float
    forward: tuple[float, float, float] = (1.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    turn: float = 0.0  # rad per unit of s (0: a straight line)
    anchor: float = 0.5  # the normalised position at which the foot is at `centre`

    def __post_init__(self) -> None:
        if not self.stance_length_m >= 0.0:
            raise ValueError("stance_length_m must be >= 0")
        if not (math.isfinite(self.turn) and math.isfinite(self.anchor)):
            raise ValueError("turn and anchor must be finite")
        if not self.lift_height_m >= 0.0:
            raise ValueError("lift_height_m must be >= 0")
        f, u = _vec(self.forward), _vec(self.up)
        if abs(np.linalg.norm(f) - 1.0) > 1e-9 or abs(np.linalg.norm(u) - 1.0) > 1e-9:
            raise ValueError("forward and up must be unit vectors")
        if abs(float(f @ u)) > 1e-9:
            raise ValueError("forward and up must be perpendicular")

    # the vectors as arrays, checked and converted once (read-only: every caller's arithmetic
    # makes new arrays); a gait step reads them some twenty times
    @cached_property
    def centre_vec(self) -> Vec:
        return _frozen(self.centre)

    @cached_property
    def forward_vec(self) -> Vec:
        return _frozen(self.forward)

    @cached_property
    def up_vec(self) -> Vec:
        return _frozen(self.up)

    @property
    def straight(self) -> bool:
        """The step is the line through `centre` with the AEP at s = 1 (the frames of a walk)."""
        return self.turn == 0.0 and self.anchor == 0.5

    def point(self, s: float) -> Vec:
        """The ground point at normalised step position `s`."""
        if not self.straight:
            return np.array(arc_point(self, s))
        return self.centre_vec + self.forward_vec * (s - 0.5) * self.stance_length_m

    def direction(self, s: float) -> Vec:
        """d point / d s at `s` (m per unit of s)."""
        if self.turn == 0.0:
            return self.forward_vec * self.stance_length_m
        a = self.turn * (s - self.anchor)
        (fx, fy, fz), (ux, uy, uz) = self.forward, self.up
        side = np.array((uy * fz - uz * fy, uz * fx - ux * fz, ux * fy - uy * fx))  # up x forward
        out: Vec = (math.cos(a) * self.forward_vec + math.sin(a) * side) * self.stance_length_m
        return out


def _sinc_cosc(a: float) -> tuple[float, float]:
    """sin(a)/a and (1 - cos a)/a, by their series near 0 (where the quotients lose digits)."""
    if abs(a) < 1e-4:
        return 1.0 - a * a / 6.0, a / 2.0 - a**3 / 24.0
    return math.sin(a) / a, (1.0 - math.cos(a)) / a


def arc_point(frame: StepFrame, s: float) -> tuple[float, float, float]:
    """The point at `s` on an arc frame (module doc), or on a line anchored off the middle."""
    sigma = s - frame.anchor
    length = frame.stance_length_m
    (cx, cy, cz), (fx, fy, fz), (ux, uy, uz) = frame.centre, frame.forward, frame.up
    if frame.turn == 0.0:
        return cx + fx * sigma * length, cy + fy * sigma * length, cz + fz * sigma * length
    sinc, cosc = _sinc_cosc(frame.turn * sigma)
    a, b = sigma * length * sinc, sigma * length * cosc
    sx, sy, sz = uy * fz - uz * fy, uz * fx - ux * fz, ux * fy - uy * fx  # up x forward
    return cx + a * fx + b * sx, cy + a * fy + b * sy, cz + a * fz + b * sz


def swing_between(start: tuple[float, float, float], end: tuple[float, float, float],
                  up: tuple[float, float, float], lift_height_m: float,
                  tau: float) -> tuple[float, float, float]:
    """A swing's position `tau` (0..1) of the way from `start` to `end` (straight, with the
    module's minimum-jerk and lift profiles): an arc's swing, and a steered leg's from where it
    lifted off to where the command now puts its AEP."""
    t = min(max(tau, 0.0), 1.0)
    m, _ = min_jerk(t)
    bump = lift_height_m * 64.0 * t**3 * (1.0 - t) ** 3
    return (start[0] + (end[0] - start[0]) * m + up[0] * bump,
            start[1] + (end[1] - start[1]) * m + up[1] * bump,
            start[2] + (end[2] - start[2]) * m + up[2] * bump)


def _frozen(values: tuple[float, float, float]) -> Vec:
    out = _vec(values).copy()
    out.setflags(write=False)
    return out


def stance_point(frame: StepFrame, s: float, s_dot: float) -> tuple[Vec, Vec]:
    """Foot position and velocity on the stance line at `s` moving at `s_dot` (units/s)."""
    if not frame.straight:
        return frame.point(s), frame.direction(s) * s_dot
    return frame.point(s), frame.forward_vec * s_dot * frame.stance_length_m


def swing_point(frame: StepFrame, liftoff: float, tau: float, duration_s: float,
                target: float = 1.0) -> tuple[Vec, Vec]:
    """Foot position and velocity `tau` (0..1) of the way through a swing of `duration_s` from
    normalised `liftoff` to `target` (the AEP by default)."""
    if not duration_s > 0.0:
        raise ValueError("duration_s must be > 0")
    t = min(max(tau, 0.0), 1.0)
    m, dm = min_jerk(t)
    bump = 64.0 * t**3 * (1.0 - t) ** 3
    dbump = 192.0 * t**2 * (1.0 - t) ** 2 * (1.0 - 2.0 * t)
    up = frame.up_vec
    if not frame.straight:  # the chord of the arc
        start = frame.point(liftoff)
        chord = frame.point(target) - start
        return (start + chord * m + up * frame.lift_height_m * bump,
                (chord * dm + up * frame.lift_height_m * dbump) / duration_s)
    span = (target - liftoff) * frame.stance_length_m
    forward = frame.forward_vec
    p = frame.point(liftoff) + forward * span * m + up * frame.lift_height_m * bump
    v = (forward * span * dm + up * frame.lift_height_m * dbump) / duration_s
    return p, v


def foot_target(frame: StepFrame, cmd: LegCommand, swing_duration_s: float) -> tuple[Vec, Vec]:
    """The body-frame foot set-point (position, velocity) for one leg's command."""
    if cmd.swing:
        return swing_point(frame, cmd.liftoff, cmd.swing_progress, swing_duration_s)
    return stance_point(frame, cmd.position, cmd.velocity)


def foot_position(frame: StepFrame, cmd: LegCommand, swing_duration_s: float) -> tuple[float, float, float]:
    """`foot_target(frame, cmd, swing_duration_s)[0]` as three floats, without the velocity:
    the walking behaviour's per-period path (`hlc.behaviours.GaitBehaviour.feet`). Per component
    the same operations in the same order as the array code of `StepFrame.point` and
    `swing_point`, so the same bits (tests/test_gait.py holds them to it); on 3-vectors the
    floats skip numpy's per-call cost, which was the whole cost."""
    if not frame.straight:
        if not cmd.swing:
            return arc_point(frame, cmd.position)
        return swing_between(arc_point(frame, cmd.liftoff), arc_point(frame, 1.0), frame.up,
                             frame.lift_height_m, cmd.swing_progress)
    length = frame.stance_length_m
    (cx, cy, cz), (fx, fy, fz) = frame.centre, frame.forward
    if not cmd.swing:  # StepFrame.point(s): centre + forward * (s - 0.5) * L
        d = cmd.position - 0.5
        return cx + fx * d * length, cy + fy * d * length, cz + fz * d * length
    if not swing_duration_s > 0.0:
        raise ValueError("duration_s must be > 0")
    t = min(max(cmd.swing_progress, 0.0), 1.0)
    m, _ = min_jerk(t)
    bump = 64.0 * t**3 * (1.0 - t) ** 3
    span = (1.0 - cmd.liftoff) * length
    d = cmd.liftoff - 0.5
    ux, uy, uz = frame.up
    h = frame.lift_height_m
    # point(liftoff) + forward * span * m + up * h * bump
    return (cx + fx * d * length + fx * span * m + ux * h * bump,
            cy + fy * d * length + fy * span * m + uy * h * bump,
            cz + fz * d * length + fz * span * m + uz * h * bump)
