"""Which sensor frame a command was computed from, and how old that makes it.

Every frame the HLC sends carries in its header's third byte (on the downlink, where the
LLC's credit and ack fields have no meaning) the *sensor reference*: the PWM period, mod 256,
of the newest sensor frame the HLC had taken in when it set the command. The period of a
sensor frame is its first tick divided by the ticks per period; the HLC computes it from the
frame's 32-bit wire tick, the LLC inverts it against its own (unwrapped) period count, so the
reference stays exact across the tick's wrap (6.2 days at 8 kHz).

A command's *age* is the LLC period that takes it minus the period of the sensor frame it was
computed from: 1 when the loop keeps up (frame p sampled in period p, the commands computed
from it taken in period p + 1). The LLC refuses a sensor-dependent command (FOOT_FORCES,
JOINT_SETPOINTS) older than `link.max_command_age_periods` and counts it as stale.
"""

from __future__ import annotations

from protocol import catalog as cat

REF_MODULO = 256  # one header byte
TICK_MASK = 0xFFFFFFFF  # the sensor frame's wire tick is 32 bits
TOO_OLD = REF_MODULO  # an age no reference within the last 255 periods gives

# the commands that depend on sensor data, so whose age matters
SENSOR_DEPENDENT = (cat.FootForces, cat.JointSetpoints)


def sensor_ref(tick32: int, ticks_per_period: int) -> int:
    """The reference of the sensor frame whose wire tick is `tick32`."""
    return (tick32 // ticks_per_period) % REF_MODULO


def split(ref: int) -> tuple[int, int]:
    """A reference as the header's two nibbles (the fields the uplink calls credit and ack)."""
    return ref >> 4 & 0xF, ref & 0xF


def join(high: int, low: int) -> int:
    """The reference a downlink frame's header nibbles carry."""
    return (high & 0xF) << 4 | (low & 0xF)


def command_age(ref: int, period: int, ticks_per_period: int) -> int:
    """Periods from the sensor frame `ref` names to `period` (the LLC's, unwrapped): the
    smallest k >= 0 whose frame, period - k, has that reference; TOO_OLD when none of the
    last 255 has (a reference from the future, or from long ago)."""
    n = ticks_per_period
    guess = (period - ref) % REF_MODULO  # exact until the 32-bit tick first wraps
    if guess <= period and sensor_ref((period - guess) * n & TICK_MASK, n) == ref:
        return guess
    for k in range(min(period, REF_MODULO - 1) + 1):
        if sensor_ref((period - k) * n & TICK_MASK, n) == ref:
            return k
    return TOO_OLD
