"""`SetpointTracking`: velocity feed-forward and integral action on a joint's set-point, for
joints that must follow a moving set-point (an air-walking leg) rather than act as springs.

Why (measured, `robot3 calibrate joints`): an unloaded pneumatic joint under the spring law
behaves as an integrator, not as a torque source. A torque request moves the valves' duties
away from their balance, the chambers' net flow is what moves the piston, so the joint's
velocity follows the request, qdot ~ tau / B_p, with an apparent damping B_p that grows with
(piston area x moment arm)^2: about 1 N m s/rad for the 3/4 in joints, 19 for a rear leg's
pair of 1-1/2 in cylinders. Under the spring K alone such a joint follows its set-point with
the time constant B_p / K (0.9 s for a rear bc_beta at K = 20): at a 1 Hz air-walk it reaches a
fifth of the commanded motion, 250 ms late. Both terms are off (0) unless PARAM_SET turns them
on for a joint (`llc.params`):

    velocity feed-forward   tau_v = B_v (qdot_set + t_L qddot_set)
    integral action         tau_i = clip(sum K_i (q_set - q) T, -i_max, i_max)

qdot_set is the set-point's own rate, a first-order low-pass (cutoff `cutoff_hz`, as the law's
velocity estimate) of its difference quotient over one period T = 1/pwm_hz: the set-point only
changes when JOINT_SETPOINTS arrive, once a period, so one missed frame gives one period of 0
and one of twice the rate, which the filter averages. qddot_set is the same filter on the
rate's difference quotient. B_v = B_p + B (the commanded damping, which the law applies to the
measured velocity) makes a joint on a steady ramp need no position error at all. The lead t_L
(s) asks for the rate the set-point will have t_L later: the valves' transport delay (tens of
ms) otherwise makes a joint overshoot where its set-point slows down (a foot's swing apex:
measured 13 mm above its path with t_L = 0, 4 with 0.05 s, when the HLC computed each set-point
from the sensor frame before the newest; the airwalk's 0.0375 s is that less the period the
loop got faster, `robot3 sim --scenario airwalk --duration 90`). The integral removes what is left
at low speed (gravity on the leg, the valves' fill/vent asymmetry); its clamp `i_max` bounds
what a stuck joint can wind up.

Real-time: `torque` runs in the tick (floats and preallocated lists only); `set_*` and `reset`
run on the link thread and store floats.
"""

from __future__ import annotations

import math

DEFAULT_INTEGRAL_LIMIT_N_M = 10.0  # what the integral may add: this project's choice


class SetpointTracking:
    def __init__(self, joints: int, pwm_hz: float, cutoff_hz: float = 10.0,
                 integral_limit_n_m: float = DEFAULT_INTEGRAL_LIMIT_N_M) -> None:
        if not (math.isfinite(pwm_hz) and pwm_hz > 0 and math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError(f"pwm_hz and cutoff_hz must be positive, got {pwm_hz}, {cutoff_hz}")
        if not (math.isfinite(integral_limit_n_m) and integral_limit_n_m >= 0):
            raise ValueError(f"integral_limit_n_m must be >= 0, got {integral_limit_n_m}")
        self.pwm_hz = float(pwm_hz)
        self.period_s = 1.0 / self.pwm_hz
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz / pwm_hz)
        self.integral_limit = float(integral_limit_n_m)
        self.velocity_ff = [0.0] * joints  # B_v, N m s / rad
        self.lead_s = [0.0] * joints  # t_L, s
        self.integral_gain = [0.0] * joints  # K_i, N m / (rad s)
        self.integral = [0.0] * joints  # N m
        self.setpoint_rate = [0.0] * joints  # rad/s, filtered
        self.setpoint_accel = [0.0] * joints  # rad/s^2, filtered
        self._prev = [math.nan] * joints  # last period's set-point; NaN: none yet

    # ---- link thread ---------------------------------------------------------------------
    def set_velocity_ff(self, joint: int, value: float) -> None:
        self.velocity_ff[joint] = float(value)

    def set_lead(self, joint: int, value: float) -> None:
        self.lead_s[joint] = float(value)

    def set_integral_gain(self, joint: int, value: float) -> None:
        """A new gain; 0 also forgets what was integrated."""
        if value == 0.0:
            self.integral[joint] = 0.0
        self.integral_gain[joint] = float(value)

    def enabled(self, joint: int) -> bool:
        return self.velocity_ff[joint] != 0.0 or self.integral_gain[joint] != 0.0

    def reset(self, joint: int) -> None:
        """The joint (re-)enters a position mode: no set-point history, nothing integrated.
        Called before the tick runs the joint in that mode (`CommandedLaw.enter_position`)."""
        self._prev[joint] = math.nan
        self.setpoint_rate[joint] = 0.0
        self.setpoint_accel[joint] = 0.0
        self.integral[joint] = 0.0

    # ---- tick ----------------------------------------------------------------------------
    def torque(self, joint: int, q_set: float, q: float) -> float:
        """tau_v + tau_i for this period (exactly 0.0 while both are off). Real-time."""
        prev = self._prev[joint]
        self._prev[joint] = q_set
        rate = self.setpoint_rate[joint]
        accel = self.setpoint_accel[joint]
        if prev == prev:  # not NaN: a previous set-point exists
            new = rate + self.alpha * ((q_set - prev) * self.pwm_hz - rate)
            accel += self.alpha * ((new - rate) * self.pwm_hz - accel)
            rate = new
            self.setpoint_rate[joint] = rate
            self.setpoint_accel[joint] = accel
        b_v = self.velocity_ff[joint]
        k_i = self.integral_gain[joint]
        if b_v == 0.0 and k_i == 0.0:
            return 0.0
        tau = b_v * (rate + self.lead_s[joint] * accel)
        if k_i != 0.0:
            i = self.integral[joint] + k_i * (q_set - q) * self.period_s
            lim = self.integral_limit
            i = lim if i > lim else -lim if i < -lim else i
            self.integral[joint] = i
            tau += i
        return tau
