"""The velocity command: what the gait follows, and the limiter every command goes through.

A `VelocityCommand` is the body's desired motion in its own frame: `vx` forward, `vy` to the
left (m/s), `yaw_rate` turning left (rad/s). A scenario's plan (`hlc.missions`) makes one each
period; teleop (`hlc.teleop`: Foxglove's /cmd_vel, the keyboard) one in each period a new one
has arrived, and none in the others. Either goes to `CommandLimiter.submit(command, t)` — the one
entry point — and the gait takes `CommandLimiter.output(t)` each period. The limiter:

- **refuses** a command with a component that is not finite (NaN, inf) and keeps the last good
  one (counted: `refused`); a submission at a time that is not finite or goes backwards is
  refused the same way;
- **clamps** each axis to its limit (`hlc.command`: |vx|, |vy|, |yaw rate|) and then scales
  the whole command down, keeping its curvature, until the fastest stance foot (the body's
  velocity at a foothold, v + omega x r) is within `max_foot_speed_m_s` (counted: `clamped`);
- **ramps**: its output moves towards the newest command along the straight line between them
  in (vx, vy, yaw rate), as fast as the axis furthest to go allows (`max_accel_m_s2` for
  each speed, `max_yaw_accel_rad_s2` for the rate). A straight path keeps the command's shape
  while it changes, and, since the set of commands within the foot-speed limit is convex, the
  output never leaves it;
- **times out**: no submission for `timeout_s` and the newest command is taken as zero (the
  robot ramps to a stop; counted once per lapse: `timeouts`; `timed_out` while it lasts). The
  contract's teleop rule (stop when /cmd_vel has not arrived for 0.5 s) is this, and nothing else:
  the teleop input holds the newest command without a clock of its own.

Why the limits are what they are (`config/robot3.toml`, `[hlc.command]`): the fastest foot at
0.12 m/s makes a full 0.12 m stride's stance last 1 s, two of the walking scenarios' 0.5 s
swings — with less, the Cruse network (mechanism 1) has to hold legs down beyond their PEP and
the stance runs into its posterior limit; |vx| may use all of it, |vy| half (a foot's sideways
reach from its foothold, by the femur and tibia, is about half its fore-aft reach by the
coxa); 0.35 rad/s turns the front feet (0.28 m from the centre) at 0.10 m/s. The accelerations
bring the walk's 0.08 m/s from rest in 1.6 s (about one stride: the posture controller's
moving target then never leads the body by much) and the plans' 0.15 rad/s in 0.75 s.

Deterministic and without I/O: the same submissions at the same times give the same outputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from config.schema import CommandConfig


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """Body-frame velocity: vx forward, vy left (m/s), yaw_rate turning left (rad/s)."""

    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0

    def finite(self) -> bool:
        return math.isfinite(self.vx) and math.isfinite(self.vy) and math.isfinite(self.yaw_rate)

    def foot_velocity(self, x: float, y: float) -> tuple[float, float]:
        """The body's velocity at body-frame point (x, y): v + omega x r."""
        return self.vx - self.yaw_rate * y, self.vy + self.yaw_rate * x

    def fastest_foot(self, footholds: Sequence[tuple[float, float]]) -> float:
        """The largest |v + omega x r| over `footholds` (body frame, m/s)."""
        return max((math.hypot(*self.foot_velocity(x, y)) for x, y in footholds), default=0.0)


STOP = VelocityCommand()


def _clamp(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


class CommandLimiter:
    """See the module doc. `footholds`: the (x, y) body-frame footholds the foot-speed limit is
    taken at (the standing pose's); `initial`: the output before any ramp (a gait that starts
    stepping at its command, as the `walk` scenario does)."""

    def __init__(self, limits: CommandConfig, footholds: Sequence[tuple[float, float]],
                 initial: VelocityCommand = STOP) -> None:
        self.limits = limits
        self.footholds = tuple((float(x), float(y)) for x, y in footholds)
        self.target = self.admissible(initial)
        self.current = self.target
        self.refused = 0
        self.clamped = 0
        self.timeouts = 0
        self._submitted_t: float | None = None
        self._t: float | None = None
        self._timed_out = False

    def admissible(self, command: VelocityCommand) -> VelocityCommand:
        """`command` within the limits: each axis clamped, then scaled to the foot speed."""
        lim = self.limits
        out = VelocityCommand(_clamp(command.vx, lim.max_forward_m_s),
                              _clamp(command.vy, lim.max_sideways_m_s),
                              _clamp(command.yaw_rate, lim.max_yaw_rate_rad_s))
        fastest = out.fastest_foot(self.footholds)
        if fastest > lim.max_foot_speed_m_s:
            k = lim.max_foot_speed_m_s / fastest
            out = VelocityCommand(out.vx * k, out.vy * k, out.yaw_rate * k)
        return out

    def submit(self, command: VelocityCommand, t: float) -> bool:
        """The newest command at time `t` (s, the behaviour's clock). False: refused (not finite,
        or `t` not finite or before the last submission); the last good command stays."""
        if not (command.finite() and math.isfinite(t)) or (self._submitted_t is not None
                                                           and t < self._submitted_t):
            self.refused += 1
            return False
        admissible = self.admissible(command)
        if admissible != command:
            self.clamped += 1
        self.target = admissible
        self._submitted_t = t
        self._timed_out = False
        return True

    def output(self, t: float) -> VelocityCommand:
        """The command the gait follows at time `t` (s; not before the last call's)."""
        last, self._t = self._t, t
        dt = 0.0 if last is None or not t > last else t - last
        if self._submitted_t is not None and t - self._submitted_t > self.limits.timeout_s:
            if not self._timed_out:
                self.timeouts += 1
                self._timed_out = True
            self.target = STOP
        self.current = self._towards(self.current, self.target, dt)
        return self.current

    @property
    def timed_out(self) -> bool:
        """The newest submission lapsed (older than `timeout_s` at the last `output`): the target
        is stop until the next one."""
        return self._timed_out

    def _towards(self, now: VelocityCommand, goal: VelocityCommand, dt: float) -> VelocityCommand:
        if now == goal:
            return now
        lim = self.limits
        steps = (abs(goal.vx - now.vx) / lim.max_accel_m_s2, abs(goal.vy - now.vy) / lim.max_accel_m_s2,
                 abs(goal.yaw_rate - now.yaw_rate) / lim.max_yaw_accel_rad_s2)
        needed = max(steps)  # seconds to get there at the limit of the axis furthest to go
        if needed <= dt:
            return goal
        k = dt / needed
        return VelocityCommand(now.vx + (goal.vx - now.vx) * k, now.vy + (goal.vy - now.vy) * k,
                               now.yaw_rate + (goal.yaw_rate - now.yaw_rate) * k)

    def summary(self) -> dict[str, int]:
        return {"commands_refused": self.refused, "commands_clamped": self.clamped,
                "command_timeouts": self.timeouts}
