"""The HLC's control step: sensor counts -> FOOT_FORCES and JOINT_SETPOINTS, once per PWM period.

    q       = the joint angles from the sensor frame's pot counts (`RobotConfig.joint_angles`)
    senses  = the feet where q puts them (forward kinematics) and which of them the strain gages
              feel loaded (`hlc.posture.foot_loads`)
    plan    = the behaviour's plan at time t (`hlc.behaviours`), given the senses
    forces  = the posture controller's foot forces for the plan's stance legs and target
              (`hlc.posture.foot_forces`, seed chapter 3), or none when the plan says so
    q_set   = each foot's set-point through the minimum strain energy IK (`hlc.ik.tracker`,
              seed chapter 5; or its trained network, `hlc.ik.network_ik`, with
              `hlc.ik.runtime = "network"`), as JOINT_SETPOINTS counts (0..4095 over
              min_rad..max_rad)

The LLC turns the forces into joint torques (tau = -J^T F) added to its joint springs about
the set-points (`llc.control`). Pure and deterministic: the same sequence of counts gives the
same messages (the estimate, the IK's warm start and the behaviour carry state from period to
period).
No I/O; what it computed is kept in `last` for the log and the status line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from config.schema import Robot3Config
from hlc import scale_kernels
from hlc.behaviours import Plan, Senses
from hlc.ik.network_ik import NetworkBodyIK
from hlc.ik.tracker import BodyIK
from hlc.posture.estimate import BodyEstimate, reference_footholds, standing_angles
from hlc.posture.foot_forces import PostureController, PostureOutput
from hlc.posture.foot_loads import FootLoads
from hlc.posture.heading import GyroHeading
from protocol import catalog as cat
from protocol.setpoints import FULL_SCALE

Array = npt.NDArray[np.float64]


class Behaviour(Protocol):
    name: str
    walks: bool  # the feet leave their footholds: the estimate tracks them (leg odometry)

    def plan(self, t: float, est: BodyEstimate, senses: Senses | None = None) -> Plan:
        ...


@dataclass(frozen=True)
class StepRecord:
    """One period's inputs and outputs, for the log."""

    t: float
    q: Array
    plan: Plan
    posture: PostureOutput | None
    estimate: BodyEstimate
    q_set: Array
    ik_error_max_m: float


class IkMisses:
    """The foot targets the run-time IK could not reach, by leg and by the plan's phase (a
    resting robot's first targets are out of its rear legs' reach while it rises; a miss
    while walking is another matter)."""

    def __init__(self, legs: tuple[str, ...]) -> None:
        self.legs = legs
        self.by_leg: dict[str, int] = {}
        self.by_phase: dict[str, int] = {}

    @property
    def total(self) -> int:
        return sum(self.by_leg.values())

    def note(self, phase: str, reached: list[bool]) -> None:
        for leg, ok in zip(self.legs, reached, strict=True):
            if not ok:
                self.by_leg[leg] = self.by_leg.get(leg, 0) + 1
                self.by_phase[phase] = self.by_phase.get(phase, 0) + 1

    def summary(self) -> dict[str, object]:
        return {"misses": self.total, "misses_by_leg": dict(sorted(self.by_leg.items())),
                "misses_by_phase": dict(sorted(self.by_phase.items()))}


class HlcController:
    """Posture + IK for one behaviour (see the module doc)."""

    def __init__(self, cfg: Robot3Config, behaviour: Behaviour) -> None:
        robot = cfg.robot
        self.robot = robot
        self.behaviour = behaviour
        self.posture = PostureController(robot, cfg.hlc.posture, track_footholds=behaviour.walks)
        self.kin = self.posture.kin
        q0 = np.array(standing_angles(self.kin))
        self.ik: BodyIK | NetworkBodyIK
        if cfg.hlc.ik.runtime == "network":
            self.ik = NetworkBodyIK.for_robot(robot, cfg.hlc.ik.weights, self.kin.joint_index, q0)
        else:
            self.ik = BodyIK.for_robot(robot, self.kin.joint_index, q0)
        self.reference_xy = reference_footholds(self.kin)
        self._lo = np.array([j.min_rad for j in robot.joints])
        self._hi = np.array([j.max_rad for j in robot.joints])
        self._range = self._hi - self._lo  # counts_of's divisor, once
        self._counts = np.empty(len(robot.joints), dtype=np.int64)
        # `RobotConfig.joint_angles` compiled (`hlc.scale_kernels`): lo + (hi - lo) * counts / full
        # per joint, the same operations in the same order (so the same bits), with the pot
        # spans and channels gathered once instead of per joint per period
        adc = robot.adc
        spans = [j.pot_span(adc.pot_margin_rad) for j in robot.joints]
        self._pot_channel = np.array([j.pot_channel for j in robot.joints], dtype=np.intp)
        self._pot_lo = np.array([lo for lo, _ in spans])
        self._pot_span = np.array([hi - lo for lo, hi in spans])
        self._pot_full = float((1 << adc.bits) - 1)
        scale_kernels.compile_now()  # here, not in a period
        self._zero_forces = (0.0,) * (3 * len(self.kin.legs))
        self.last: StepRecord | None = None
        self.ik_misses = IkMisses(self.kin.legs)
        self._k_swing = cfg.hlc.gait.swing_stiffness_n_m
        self._d_swing = cfg.hlc.gait.swing_damping_n_s_m
        self._last_feet: list[list[float]] | None = None  # last period's feet and targets
        self._last_targets: list[list[float]] | None = None
        self.steps = 0
        # the rate gyro's heading (`hlc.posture.heading`), when the robot has one
        self.heading = GyroHeading(robot.gyro, adc.bits) if robot.gyro.enabled else None
        self._gyro_channel = robot.gyro.channel
        self.foot_loads = FootLoads(robot)
        self._touchdown_n = cfg.hlc.gait.touchdown_force_n  # 0: no sensing

    def setpoint_counts(self, q: Array) -> tuple[int, ...]:
        """`protocol.setpoints.counts_of(q, lo, hi)`, compiled with its range hoisted (the same
        operations: clip, minus lo, over hi - lo, times full scale, round half even)."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        if not scale_kernels.setpoint_counts(q, self._lo, self._hi, self._range, float(FULL_SCALE),
                                             self._counts):
            raise ValueError(f"set-points must be finite, got {q.tolist()}")
        return tuple(self._counts.tolist())

    def joint_angles(self, counts: npt.ArrayLike) -> Array:
        """`RobotConfig.joint_angles(counts)` as an array (see `__init__`: the same bits)."""
        q: Array = scale_kernels.joint_angles(np.asarray(counts, dtype=np.float64), self._pot_channel,
                                              self._pot_lo, self._pot_span, self._pot_full)
        return q

    def step(self, counts: npt.ArrayLike, t: float, dt: float) -> tuple[cat.FootForces, cat.JointSetpoints]:
        """One period at time `t` (s since the behaviour started), `dt` since the last step."""
        q = self.joint_angles(counts)
        measured = self.kin.feet_and_jacobians(q)  # one forward-kinematics pass for the period
        est = self.posture.estimator.previous if self.steps else self._estimate(q, measured)[0]
        senses = self._senses(counts, measured[0])
        plan = self.behaviour.plan(t, est, senses)
        loaded = None if senses is None else senses.loaded
        out: PostureOutput | None = None
        if plan.posture:
            heading = self.heading
            if heading is None:
                out = self.posture.step(q, plan.stance, plan.target, dt, None, loaded, measured)
            else:  # the feet's yaw while they are planted, the gyro's while walking
                planted = all(plan.stance) and not plan.phase.endswith("walking")
                source = heading.advance(float(counts[self._gyro_channel]), dt, planted)  # type: ignore[index,arg-type]
                out = self.posture.step(q, plan.stance, plan.target, dt, source, loaded, measured)
                heading.observe(self.posture.estimator.feet_yaw, out.estimate.yaw,
                                planted and plan.phase == "standing", dt)
            est, feet = out.estimate, out.feet
            forces = out.foot_forces
        else:
            forces = self._zero_forces
            est, feet = self._estimate(q, measured)  # the estimate for the log and the status line only
        forces = self._swing_forces(feet, plan, forces, dt)
        q_set, results = self.ik.solve(plan.feet)
        self.ik_misses.note(plan.phase, [r.reached for r in results])
        self.steps += 1
        self.last = StepRecord(t, q, plan, out, est, q_set, max(r.error_m for r in results))
        return cat.FootForces(force=forces), cat.JointSetpoints(position=self.setpoint_counts(q_set))

    def _senses(self, counts: npt.ArrayLike, feet: Array) -> Senses | None:
        """This period's senses (module doc); None when `hlc.gait.touchdown_force_n` is 0."""
        if self._touchdown_n <= 0.0:
            return None
        loads = self.foot_loads.loads(counts)
        return Senses(feet, tuple(bool(f >= self._touchdown_n) for f in loads.tolist()))

    def _swing_forces(self, feet: Array, plan: Plan, forces: tuple[float, ...],
                      dt: float) -> tuple[float, ...]:
        """A swinging foot (every foot, when air-walking) gets a Cartesian spring and damper to
        its set-point on top of the joint springs: the joint springs alone lift and carry a leg
        too slowly (measured: 1-13 mm of a 50 mm lift). As FOOT_FORCES are ground reactions,
        the force on the foot is minus the entry. `feet`: this period's foot centres (body
        frame), from the forward kinematics the estimate ran."""
        # the velocities are differences over one period, so both are kept every period; plain
        # floats (rows of three: numpy's per-call cost is the whole cost here), each element
        # the same operations as the arrays' were
        feet_l: list[list[float]] = feet.tolist()
        targets: list[list[float]] = np.asarray(plan.feet, dtype=np.float64).tolist()
        last_feet, last_targets = self._last_feet, self._last_targets
        self._last_feet, self._last_targets = feet_l, targets
        if plan.posture and all(plan.stance):
            return forces
        if last_feet is None or last_targets is None or not dt > 0:
            last_feet = last_targets = None  # no velocities yet: zero, as np.zeros_like was
        k, d = self._k_swing, self._d_swing
        out = list(forces)
        for i, stance in enumerate(plan.stance):
            if plan.posture and stance:
                continue
            p, f = targets[i], feet_l[i]
            for a in range(3):
                vel = 0.0 if last_feet is None else (f[a] - last_feet[i][a]) / dt
                target_vel = 0.0 if last_targets is None else (p[a] - last_targets[i][a]) / dt
                out[3 * i + a] = -(k * (p[a] - f[a]) + d * (target_vel - vel))
        return tuple(out)

    def _estimate(self, q: Array, measured: tuple[Array, Array]) -> tuple[BodyEstimate, Array]:
        """The estimate with every foot down, and the body-frame feet it came from (`measured`:
        the period's forward kinematics at `q`)."""
        every = np.ones(len(self.kin.legs), dtype=bool)
        est, feet, _, _ = self.posture.estimator.step_padded(q, every, None, None, measured)
        return est, feet
