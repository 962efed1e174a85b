"""The simulated rate gyro (`robot.gyro`, `sim.gyro`): an addition beyond the seed's Robot 3.

Robot 3 had no yaw reference: its body estimate (seed 3.2) gets yaw from the feet, which cannot
see the feet slipping round (issue 23). A real robot would carry a single-axis MEMS rate gyro
on the body, its analog output on a spare ADC input; this is that part:

    w     = the body's angular velocity about its own z axis (rad/s; + turning left),
            from MuJoCo's world-frame angular velocity and the body's z axis: w = omega . R e_z
    y    += (1 - e^(-dt/tau)) (w - y)       once per rigid-body step, tau = 1 / (2 pi bandwidth)
                                            (the part's output filter; bandwidth 0: y = w)
    rate  = y + bias + N(0, noise)          at each sample (noise: one seeded `random.Random`)
    value = mid + (mid / full_scale) rate   in counts, float

`value` goes on through the ADC chain of `sim_backend.sensors` (its noise, filter and faults,
rounding, the rails) like any channel's: `Sensors.attach` wires it in. Deterministic: the same
config and the same valve history give the same counts. No I/O.
"""

from __future__ import annotations

import math
import random
from typing import Protocol

from config.schema import Robot3Config


class BodyMotion(Protocol):
    """What the gyro reads of the rigid body (`sim_backend.mechanics.Mechanics`)."""

    def body_pose(self) -> tuple[float, float, float, float, float, float]: ...

    def body_velocity(self) -> object: ...


def body_z_rate(pose: tuple[float, ...], velocity: object) -> float:
    """The angular velocity about the body's own z axis (rad/s): the world-frame angular
    velocity (`velocity[3:6]`) along the body's z axis, R e_z with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = pose[3], pose[4], pose[5]
    wx, wy, wz = (float(v) for v in velocity[3:6])  # type: ignore[index]
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    ez = (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)
    return wx * ez[0] + wy * ez[1] + wz * ez[2]


class GyroModel:
    """One rate gyro: `follow` after every rigid-body step, `value` at every sample."""

    def __init__(self, cfg: Robot3Config) -> None:
        g, sg = cfg.robot.gyro, cfg.sim.gyro
        self.channel = g.channel
        self.mid = cfg.robot.adc.max_count / 2.0
        self.counts_per_rad_s = self.mid / g.full_scale_rad_s
        self.bias = sg.bias_rad_s
        self.noise = sg.noise_rad_s
        self.seed = sg.seed
        dt = 1.0 / cfg.sim.mechanics_hz
        # the step's share of the way to the input; 1 without a filter (bandwidth 0)
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * sg.bandwidth_hz * dt) if sg.bandwidth_hz > 0 else 1.0
        self.reset()

    @classmethod
    def for_config(cls, cfg: Robot3Config) -> GyroModel | None:
        """The model when the robot has a gyro, else None."""
        return cls(cfg) if cfg.robot.gyro.enabled else None

    def reset(self) -> None:
        self.rate = 0.0  # the filtered true rate (rad/s): the body starts at rest
        self._gauss = random.Random(self.seed).gauss

    def follow(self, body: BodyMotion) -> None:
        """Advance the output filter by one rigid-body step on the body's new state."""
        self.rate += self.alpha * (body_z_rate(body.body_pose(), body.body_velocity()) - self.rate)

    def value(self, tick: int) -> float:
        """The analog output at a sample (counts, float, before the ADC's own chain)."""
        rate = self.rate + self.bias
        if self.noise:
            rate += self._gauss(0.0, self.noise)
        return self.mid + self.counts_per_rad_s * rate
