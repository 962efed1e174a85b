"""The posture controller's step (seed chapter 3): joint angles -> FOOT_FORCES.

    est  = somatosensory estimate (estimate.py, section 3.2) from forward kinematics
    F, M = virtual model (virtual_model.py, section 3.3), heading frame
    n, c = force distribution (distribution.py, section 3.4) with stance weights w ramped
           0 <-> 1 over `ramp_s` as legs merge into and out of stance (section 4.2)
    F_l  = n_l F_z (c_xl, c_yl, 1), turned into the body frame: F_l,body = C_h^T F_l

The output `foot_forces` is `protocol.catalog.FootForces.force`: the desired ground reaction
on each foot, body frame, N, legs in config order (L1 R1 L2 R2 L3 R3), x y z each; the LLC
turns it into tau = -J^T F (`llc.control.background`). A leg with w = 0 gets zero force.

Deterministic (no clocks, no randomness: state is the weights and the last estimate). The
first step takes the stance flags as the weights (no ramp from nothing); after that each
weight moves towards its flag by dt / ramp_s per step (ramp_s = 0: at once). No I/O.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from config.schema import PostureConfig, RobotConfig
from hlc.posture.distribution import Distribution, distribute, distribute_padded
from hlc.posture.estimate import BodyEstimate, BodyEstimator, YawSource, estimate_from_feet, heading_rotation
from hlc.posture.virtual_model import Target, VirtualModel
from kinematics.legs import LegKinematics

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PostureOutput:
    """One step's command and what led to it (for logging)."""

    foot_forces: tuple[float, ...]  # 3 per leg, body frame, FOOT_FORCES order
    estimate: BodyEstimate
    force: Array  # (3,) virtual F on the body, heading frame, N
    moment: Array  # (3,) virtual M about the body origin, heading frame, N m
    n: Array  # (legs,) load responsibilities
    c: Array  # (legs, 2) push directions
    cop: tuple[float, float]  # realised centre of pressure (heading frame, m)
    cop_desired: tuple[float, float]  # Eq. (16)
    feasible: bool  # the COP was reachable
    weights: Array  # (legs,) stance weights used
    distribution: Distribution
    feet: Array  # (legs, 3) foot centres in the body frame from the step's forward kinematics


class PostureController:
    """Estimate -> virtual model -> distribution, one call per HLC period."""

    def __init__(self, robot: RobotConfig, gains: PostureConfig | None = None,
                 reference_xy: npt.ArrayLike | None = None, track_footholds: bool = False) -> None:
        self.kin = LegKinematics(robot)
        self.gains = gains if gains is not None else PostureConfig()
        ref = None if reference_xy is None else np.asarray(reference_xy, dtype=np.float64)
        self.estimator = BodyEstimator(self.kin, ref, track_footholds)
        self.model = VirtualModel(self.gains)
        self.legs = len(self.kin.legs)
        self.weights = np.zeros(self.legs)
        self._started = False
        self._joints = np.array([len(s) for s in self.kin.slots], dtype=np.int64)  # per leg
        # the compiled distribution and estimate compile (or load numba's cache) here, not in a period
        legs = self.legs
        distribute(np.zeros((legs, 3)), np.ones(legs), np.array((0.0, 0.0, 1.0)), np.zeros(3),
                   [np.eye(3, len(s)) for s in self.kin.slots])
        estimate_from_feet(np.zeros((legs, 3)), np.ones(legs, dtype=bool), np.zeros((legs, 2)))

    def reset(self) -> None:
        self._started = False
        self.weights[:] = 0.0
        self.model.reset()

    def update_weights(self, stance: Array, dt: float) -> Array:
        """Ramp each leg's stance weight towards its flag (section 4.2)."""
        if not self._started:
            self.weights[:] = stance
            self._started = True
        elif self.gains.ramp_s <= 0.0:
            self.weights[:] = stance
        else:
            rate = dt / self.gains.ramp_s
            # np.clip's value, without its Python-level wrapper (a third of this call's cost)
            self.weights += np.minimum(np.maximum(stance - self.weights, -rate), rate)
        return self.weights

    def step(self, joint_angles: npt.ArrayLike, stance_flags: npt.ArrayLike, target: Target,
             dt: float, yaw: YawSource | None = None, loaded: npt.ArrayLike | None = None,
             measured: tuple[Array, Array] | None = None) -> PostureOutput:
        """One step: config-order joint angles (rad), per-leg stance flags, the target, the
        time since the last step (s); `yaw`, `loaded`, `measured`: the estimate's yaw source
        other than the feet, each foot's strain-gage verdict, the forward kinematics already run
        (`BodyEstimator.step_padded`). The distribution's weights follow the plan's stance."""
        mask = np.asarray(stance_flags, dtype=np.float64).reshape(self.legs) > 0.5
        stance = mask.astype(np.float64)
        est, feet, level, jac = self.estimator.step_padded(joint_angles, mask, yaw, loaded, measured)
        weights = self.update_weights(stance, dt).copy()
        force, moment = self.model.step(est, target, dt)
        ch = heading_rotation(est.roll, est.pitch)
        # every leg's C_h J_l in one stacked matmul on the zero-padded Jacobians: per leg the
        # same BLAS product as `ch @ J_l` on its own columns (measured bit for bit,
        # tests/test_posture.py), without six calls and the re-padding `distribute` does
        jac_level = np.matmul(ch, jac)
        g = self.gains
        dist = distribute_padded(level, weights, force, moment, jac_level, self._joints, g.min_fz_n,
                                 g.max_fz_n, g.max_push_ratio)
        body = dist.forces @ ch  # rows: C_h^T F_l
        return PostureOutput(tuple(body.reshape(-1).tolist()), est, force, moment, dist.n, dist.c,
                             dist.cop, dist.cop_desired, dist.feasible, weights, dist, feet)


def benchmark(robot: RobotConfig | None = None, steps: int = 2000, repeats: int = 5,
              quiet: bool = False) -> float:
    """Median `PostureController.step` time (us) with six stance legs, standing pose plus a
    small moving wobble; prints it unless `quiet`."""
    from hlc.posture.estimate import standing_angles

    if robot is None:
        from config import load_config

        robot = load_config().robot
    ctl = PostureController(robot)
    q0 = np.array(standing_angles(ctl.kin))
    stance = np.ones(ctl.legs)
    target = Target()
    medians = []
    for _ in range(repeats):
        times = []
        for k in range(steps):
            q = q0 + 0.02 * np.sin(0.01 * k + np.arange(len(q0)))
            t0 = time.perf_counter()
            ctl.step(q, stance, target, 1.0 / 80.0)
            times.append(time.perf_counter() - t0)
        medians.append(statistics.median(times))
    us = 1e6 * statistics.median(medians)
    if not quiet:
        print(f"posture_step_us (median, six stance legs): {us:.1f}")
    return us
