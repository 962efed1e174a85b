"""The posture controller's moving target under a velocity command (the seed's "dog-track
bunny", section 3.3), in the reference foothold frame.

The target's path integrates the command: its heading psi by the yaw rate, its position by the
body-frame velocity turned by psi (x' = cos psi vx - sin psi vy, y' = sin psi vx + cos psi vy).
The target handed to the virtual model is the path on a leash to the estimate, in the path's
heading frame:

- along the heading it runs at most `lead_m` ahead of (or behind) the body, always: a body held
  back (a slipping foot, a stall) must not wind the fore-aft spring up into forces the feet
  cannot hold;
- across it, and in yaw, it is the path itself while the command holds that axis still (a
  walk holds its line and its heading: the springs pull the body back onto them); while the
  command moves that axis the path runs ahead of the body, in the direction it moves, by at
  most `LEAD_S` of that motion (a turn at 0.25 rad/s: 0.1 rad, so the yaw spring asks for at
  most 50 N m/rad x 0.1 = 5 N m; the stance strokes do the turning). The lead shrinks with the
  command, so a turn that ramps to a stop leaves its heading target where the body is, not a
  lead ahead of it. A body ahead of the path (an overshoot) is not held: the spring brings it
  back;
- whenever the command changes the path is put where the target is, so that when an axis
  stops (a turn ends, a ramp reaches zero) the target does not jump to where a path that ran
  ahead had got to.

Its velocity is the path's: the command turned into the reference frame. Pure and
deterministic; no I/O.
"""

from __future__ import annotations

import math

from hlc.command import VelocityCommand
from hlc.posture.estimate import BodyEstimate
from hlc.posture.virtual_model import Target, wrap

LEAD_S = 0.4  # how much of the commanded sideways or turning motion the target may lead by


def _leash(error: float, lead: float) -> float:
    return min(max(error, -lead), lead)


def _ahead(error: float, rate: float, lead_s: float) -> float:
    """`error` (the path less the body) limited to `lead_s` of `rate` in `rate`'s direction."""
    if rate > 0.0:
        return min(error, rate * lead_s)
    if rate < 0.0:
        return max(error, rate * lead_s)
    return error


class MovingTarget:
    """See the module doc. `heading_rad`: the path's heading at the start."""

    def __init__(self, heading_rad: float = 0.0, lead_m: float = 0.02, lead_s: float = LEAD_S) -> None:
        self.heading = heading_rad
        self.lead_m = lead_m
        self.lead_s = lead_s
        self._start: tuple[float, float] | None = None  # the path's origin (the body's, at first)
        self._dx = 0.0  # the path's travel from its origin
        self._dy = 0.0

    def step(self, command: VelocityCommand, changed: bool, dt: float, est: BodyEstimate,
             height: float) -> Target:
        """The target for this period: the path advanced by `command` over `dt`, on its leash
        to `est`; `changed`: the command is not last period's (the path is re-based)."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        if dt > 0.0:
            self._dx += (c * command.vx - s * command.vy) * dt
            self._dy += (s * command.vx + c * command.vy) * dt
            self.heading += command.yaw_rate * dt
            c, s = math.cos(self.heading), math.sin(self.heading)
        if self._start is None:
            self._start = (est.x, est.y)
        px, py = self._start[0] + self._dx, self._start[1] + self._dy
        along = _leash(c * (px - est.x) + s * (py - est.y), self.lead_m)
        across = -s * (px - est.x) + c * (py - est.y)
        held_back = across - _ahead(across, command.vy, self.lead_s) if command.vy != 0.0 else 0.0
        # the along coordinate from the estimate's side (est + leash), the across one from the
        # path's side (the path less what the leash holds back): the same point either way, and
        # so for a straight walk x = est.x + along, y = the path's y, to the bit
        base = c * est.x + s * est.y + along
        side = -s * px + c * py - held_back
        x, y = c * base - s * side, s * base + c * side
        yaw = self.heading
        if command.yaw_rate != 0.0:
            yaw = est.yaw + _ahead(wrap(self.heading - est.yaw), command.yaw_rate, self.lead_s)
        if changed:
            self._start, self._dx, self._dy, self.heading = (x, y), 0.0, 0.0, yaw
        return Target(x=x, y=y, height=height, yaw=yaw, vx=c * command.vx - s * command.vy,
                      vy=s * command.vx + c * command.vy, yaw_rate=command.yaw_rate)
