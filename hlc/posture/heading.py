"""The heading from the rate gyro (`robot.gyro`; an addition beyond the seed, issue 23).

The seed's body estimate (3.2) takes yaw from the feet: exact while they stay on their
footholds, blind to their slipping round while walking (measured: the true heading wandered
2-7 deg while the feet's stayed within 2 deg of 0). The gyro sees the body turn whatever the
feet do, but integrates its bias. So each source where it is good:

- **Planted** (every foot in stance and the plan not walking: rising, standing, push-ups): the
  feet's yaw, plus the offset the gyro's heading had from it when the robot last stopped (none
  at the start), so the heading does not jump at a stop. The gyro's integral is re-anchored
  there every period.
- **Walking**: the gyro's integral from the last planted period, heading += (rate - bias) dt.
- **The bias**, learned while the robot stands settled (the plan's "standing": after the rise,
  every foot down), against the feet: bias = (sum rate dt - the feet's yaw change) / time, over
  all settled standing so far. Against the feet, not against zero, because a standing robot
  still rocks (measured: +-0.1 deg of true yaw in the 1.5 s before the walk, 0.13 deg/s of mean
  rate over it, 8 deg in a minute if taken as bias), and the planted feet follow that rocking to
  +-0.02 deg. The rise is not used: the feet slide as the legs extend (the body moves 7 cm).
  Learned at every stand, so a bias that wanders (temperature) is re-learned at each stop.
- **A fault**: a reading at either rail (saturated or broken) or not finite is not integrated
  and is counted; `FAIL_AFTER` in a row and the gyro is given up for the run: the heading falls
  back to the feet's (plus the offset then), i.e. the robot without a gyro.

Pure and deterministic (no clock, no I/O): the controller calls `advance` with the period's
gyro counts before the estimate and `observe` with the estimate after.
"""

from __future__ import annotations

import math

from config.schema import GyroConfig
from hlc.posture.estimate import YawSource
from hlc.posture.virtual_model import wrap

FAIL_AFTER = 8  # faulted readings in a row (0.1 s at 80 Hz) and the gyro is given up
MIN_LEARN_S = 0.5  # settled standing before the bias is taken from it


class GyroHeading:
    """See the module doc. `yaw` is the heading (rad, reference foothold frame)."""

    def __init__(self, gyro: GyroConfig, bits: int) -> None:
        self.gyro = gyro
        self.bits = bits
        self.max_count = (1 << bits) - 1
        self.yaw = 0.0
        self.bias = 0.0  # rad/s
        self.offset = 0.0  # heading - the feet's yaw, kept while walking, used when planted
        self.faults = 0  # readings refused, in total
        self.failed = False
        self._in_row = 0
        self._gyro_yaw = 0.0
        self._rate_dt = 0.0  # this period's (rate dt), for the bias
        self._ok = False  # this period's reading was taken
        self._planted = True
        self._learned_s = 0.0
        self._sum_rate_dt = 0.0
        self._sum_feet = 0.0
        self._last_feet: float | None = None  # the feet's yaw at the last settled period

    def advance(self, counts: float, dt: float, planted: bool) -> YawSource:
        """Take this period's reading; the yaw source for this period's estimate."""
        self._planted = planted
        ok = math.isfinite(counts) and 0 < counts < self.max_count
        self._rate_dt = 0.0
        self._ok = ok
        if not ok:
            self.faults += 1
            self._in_row += 1
            if self._in_row >= FAIL_AFTER:
                self.failed = True
        else:
            self._in_row = 0
            self._rate_dt = self.gyro.rate_of_counts(counts, self.bits) * dt
        if planted or self.failed:
            offset = self.offset
            return lambda feet: feet + offset
        self._gyro_yaw += self._rate_dt - self.bias * dt if ok else 0.0
        held = self._gyro_yaw
        return lambda feet: held

    def observe(self, feet_yaw: float, yaw: float, settled: bool, dt: float) -> None:
        """After the estimate: the feet's own yaw, the yaw the estimate took, and whether the
        robot stood settled this period (the bias is learned then)."""
        self.yaw = yaw
        self.offset = wrap(yaw - feet_yaw)
        if self._planted or self.failed:
            self._gyro_yaw = yaw  # the integral restarts from here when the walk does
        if not (settled and self._planted) or self.failed or not self._ok:
            self._last_feet = None
            return
        if self._last_feet is not None:
            self._sum_rate_dt += self._rate_dt
            self._sum_feet += wrap(feet_yaw - self._last_feet)
            self._learned_s += dt
            if self._learned_s >= MIN_LEARN_S:
                self.bias = (self._sum_rate_dt - self._sum_feet) / self._learned_s
        self._last_feet = feet_yaw

    def summary(self) -> dict[str, object]:
        return {"gyro_bias_rad_s": self.bias, "gyro_learned_s": self._learned_s,
                "gyro_faults": self.faults, "gyro_failed": self.failed}
