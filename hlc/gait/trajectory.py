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

Positions in m, velocities in m/s, in the body frame; these are the set-points an IK consumes.
"""

from __future__ import annotations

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
    """Where one leg steps: the stance line's centre on the ground, its axis, its length."""

    centre: tuple[float, float, float]
    stance_length_m: float
    lift_height_m: float
    forward: tuple[float, float, float] = (1.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if not self.stance_length_m > 0.0:
            raise ValueError("stance_length_m must be > 0")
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

    def point(self, s: float) -> Vec:
        """The ground point at normalised step position `s`."""
        return self.centre_vec + self.forward_vec * (s - 0.5) * self.stance_length_m


def _frozen(values: tuple[float, float, float]) -> Vec:
    out = _vec(values).copy()
    out.setflags(write=False)
    return out


def stance_point(frame: StepFrame, s: float, s_dot: float) -> tuple[Vec, Vec]:
    """Foot position and velocity on the stance line at `s` moving at `s_dot` (units/s)."""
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
    span = (target - liftoff) * frame.stance_length_m
    forward, up = frame.forward_vec, frame.up_vec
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
