"""The LLC's background work: leg Jacobians, linkage moment arms and the foot-force
feed-forward, computed at the PWM rate and handed to the tick without a lock.

The seed's LLC has a low-priority background process "continuously calculating several
essential kinematic transformations, such as Jacobians and joint linkage transmission
factors" (section 6.1, Figure 28), which the PWM ISR reads from memory. Here that is
`BackgroundKinematics.step(raw_counts)`: the daemon's link thread (or the lockstep loop) calls
it once per PWM period (80 Hz) with the latest raw ADC frame; it has no thread of its own.
Each step computes, at the joint angles the pots read:

- every leg's foot position and 3 x n_l foot Jacobian (`kinematics.legs`, body frame);
- every joint's moment arm r(q) and its slope dr/dq (`kinematics.linkage`, the same linkage
  the simulator's plant uses; the LLC does not depend on the simulator);
- the feed-forward torque of every joint from the posture controller's foot forces,
  tau = -J^T F (below), with the newest FOOT_FORCES the link thread handed over
  (`set_foot_forces`);

and publishes them as ONE immutable `KinematicsTable` (a frozen dataclass of tuples) with a
single attribute store (`self.published = table`, atomic under the GIL). The tick reads the
reference once and indexes tuples: it sees the old table or the new one, never a mix, and
nothing it reads can change under it. No lock anywhere, so nothing can block the tick.

Force sign (FOOT_FORCES, `protocol.catalog.FootForces`): F_l is the desired *ground-reaction*
force on leg l's foot (the ground's force on the foot), body frame, N. That is the seed's
F_l of Eq. (1) and Eq. (5): "forces ... applied by the leg, l, on the body", which sum to the
virtual force F on the body (through a massless leg, the leg passes the ground's force on to
the body unchanged), so in standing F_z > 0 and the forces sum to the weight. Eq. (4)'s
J^T F_l is the moment of F_l about each joint (D^T picks the axis components of W_i x F_l),
i.e. the load torque the ground puts on the joints, which the actuators must balance. With
this project's convention (positive torque acts on the distal segment and increases q,
`llc.control.joint_law` and `kinematics.linkage`) and J = dp_foot/dq (`kinematics.legs`):

    tau_ff = J^T (-F_l) = -J^T F_l

the torque with which the leg pushes its foot against the ground with -F_l, so that the
ground pushes back with F_l (virtual work: tau . dq = (-F_l) . dp). Equivalently
tau_ff = J_b^T F_l with J_b = -J the Jacobian of the body relative to the foot (Pratt's
virtual model control, which the seed follows). Standing, F_z > 0 gives a negative (femur
down) CTF torque. A leg not in stance is sent zero force and gets zero torque.

Forces are validated where they enter (`set_foot_forces`): finite, and each foot's |F| at
most `max_force_n`; anything else is a ValueError naming the leg and the component. The step
itself never validates and the tick never does.

Before the first step the table is at mid-range angles with zero forces (`seq` 0). Forces
handed over take effect at the next step (at most one PWM period later); call
`set_foot_forces` before `step` in the same period for the newest. With |F| <= 400 N and no
Jacobian column longer than 0.42 m (sampled over the ranges), |tau_ff| <= 168 N m, inside
`SpringLaw`'s `max_torque` (200 N m).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from kinematics.legs import LegKinematics, Rows, Vec3
from kinematics.linkage import Transmissions
from llc.control import background_kernels

if TYPE_CHECKING:
    from config.schema import Robot3Config, RobotConfig

Array = npt.NDArray[np.float64]

MAX_FOOT_FORCE_N = 400.0  # default bound on each foot's |F|: 3 x the robot's weight (133 N)
AXES = ("x", "y", "z")
_FLOATS = {float}


@dataclass(frozen=True, slots=True)
class KinematicsTable:
    """One background step's results; immutable, replaced whole (config joint / leg order)."""

    seq: int  # background steps so far (0: the initial table)
    q: tuple[float, ...]  # joint angles it was computed at, rad
    feet: tuple[Vec3, ...]  # foot centres, body frame, m, per leg
    jacobians: tuple[Rows, ...]  # per leg: 3 rows x n_l joints, m/rad
    moment_arm: tuple[float, ...]  # r(q) per joint, m (positive)
    moment_arm_slope: tuple[float, ...]  # dr/dq per joint, m/rad^2 (0 beyond the range)
    forces: tuple[float, ...]  # the foot forces used: 3 per leg (x, y, z), N, ground on foot
    tau_ff: tuple[float, ...]  # feed-forward torque per joint, N m: -(J^T F)_j


class FootForceFeedforward:
    """Foot forces -> joint torques: validation where they enter, and tau = -J^T F.

    Forces come in `kinematics.legs`' leg order, the config's (FOOT_FORCES: L1 R1 L2 R2 L3 R3)."""

    def __init__(self, kinematics: LegKinematics, max_force_n: float = MAX_FOOT_FORCE_N) -> None:
        if not (math.isfinite(max_force_n) and max_force_n > 0.0):
            raise ValueError(f"max_force_n must be positive and finite, got {max_force_n}")
        self.kinematics = kinematics
        self.legs = kinematics.legs
        self.max_force_n = float(max_force_n)
        self.zero: tuple[float, ...] = (0.0,) * (3 * len(self.legs))

    def validate(self, forces: Sequence[float] | Sequence[Sequence[float]] | Array) -> tuple[float, ...]:
        """The forces as a flat tuple (3 per leg), or ValueError naming the leg and component.
        Accepts FOOT_FORCES' flat 18 values or (legs, 3)."""
        if type(forces) is tuple and self._usable(forces):  # FOOT_FORCES' own: as it is
            return forces
        values = list(forces.reshape(-1)) if isinstance(forces, np.ndarray) else _flatten(forces)
        need = 3 * len(self.legs)
        if len(values) != need:
            raise ValueError(f"foot forces: need {need} values (x, y, z per leg {self.legs}), "
                             f"got {len(values)}")
        out: list[float] = []
        lim = self.max_force_n
        for i, leg in enumerate(self.legs):
            f = []
            for k, axis in enumerate(AXES):
                v = values[3 * i + k]
                if type(v) is float and -lim <= v <= lim:  # the usual case (NaN fails it)
                    f.append(v)
                    continue
                if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                    raise ValueError(f"foot force of leg {leg}: f{axis} must be a number, got {v!r}")
                fv = float(v)
                if not math.isfinite(fv):
                    raise ValueError(f"foot force of leg {leg}: f{axis} must be finite, got {fv}")
                if abs(fv) > lim:
                    raise ValueError(f"foot force of leg {leg}: f{axis} {fv:g} N is beyond ±{lim:g} N")
                f.append(fv)
            norm = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
            if norm > lim:
                raise ValueError(f"foot force of leg {leg}: |F| {norm:.6g} N (fx {f[0]:g}, fy {f[1]:g}, "
                                 f"fz {f[2]:g}) is beyond {lim:g} N")
            out += f
        return tuple(out)

    def _usable(self, forces: tuple[object, ...]) -> bool:
        """A flat tuple of floats that `validate`'s checks below all pass (the usual message,
        some 18 type checks and ABC look-ups cheaper); False sends it through them."""
        if len(forces) != len(self.zero) or set(map(type, forces)) != _FLOATS:
            return False
        lim = self.max_force_n
        values: tuple[float, ...] = forces  # type: ignore[assignment]  # floats, checked above
        for i in range(0, len(values), 3):
            fx, fy, fz = values[i], values[i + 1], values[i + 2]
            if not (-lim <= fx <= lim and -lim <= fy <= lim and -lim <= fz <= lim):  # NaN fails
                return False
            if math.sqrt(fx * fx + fy * fy + fz * fz) > lim:
                return False
        return True

    def torques(self, jacobians: Sequence[Rows], forces: Sequence[float]) -> tuple[float, ...]:
        """tau = -J^T F per joint (config order, N m) from `LegKinematics.solve`'s per-leg
        Jacobian rows and validated flat forces (3 per leg). Plain floats."""
        tau = [0.0] * self.kinematics.n_joints
        for i, (joints, (jx, jy, jz)) in enumerate(zip(self.kinematics.joint_index, jacobians, strict=True)):
            fx, fy, fz = forces[3 * i], forces[3 * i + 1], forces[3 * i + 2]
            if fx == 0.0 and fy == 0.0 and fz == 0.0:
                continue  # a leg not in stance
            for k, j in enumerate(joints):
                tau[j] = -(jx[k] * fx + jy[k] * fy + jz[k] * fz)
        return tuple(tau)


def _flatten(forces: Sequence[float] | Sequence[Sequence[float]]) -> list[object]:
    values: list[object] = []
    for item in forces:
        if isinstance(item, Sequence) and not isinstance(item, str):
            values += list(item)
        else:
            values.append(item)
    return values


class BackgroundKinematics:
    """The LLC's background step and the lock-free table the tick reads (see the module doc).

    `stroke_margin`: the cylinder linkage's sizing (`kinematics.linkage.Transmissions`; the
    config keeps it under `sim.pneumatics` with the rest of the cylinder geometry)."""

    def __init__(self, robot: RobotConfig, stroke_margin: float, *,
                 max_force_n: float = MAX_FOOT_FORCE_N) -> None:
        self.kinematics = LegKinematics(robot)
        self.transmissions = Transmissions(robot.joints, stroke_margin)
        self.feedforward = FootForceFeedforward(self.kinematics, max_force_n)
        self.legs = self.kinematics.legs
        self.names = tuple(j.name for j in robot.joints)
        full = (1 << robot.adc.bits) - 1
        self._channels = np.array([j.pot_channel for j in robot.joints], dtype=np.intp)
        spans = [j.pot_span(robot.adc.pot_margin_rad) for j in robot.joints]
        self._min_rad = np.array([lo for lo, _ in spans])
        self._rad_per_count = np.array([(hi - lo) / full for lo, hi in spans])
        self._forces: tuple[float, ...] = self.feedforward.zero  # replaced whole (link thread)
        self._seq = 0
        # the compiled step's constants, packed, and its one output buffer with a view of
        # each output (`background_kernels.step`): the table copies the views out as tuples
        kin = self.kinematics
        joints, slots, self._geom = kin.padded_chains()
        self._chain, self._linkage, self._scalars = background_kernels.pack(
            joints, slots, self.transmissions.slope_constants(), self._channels, self._min_rad,
            self._rad_per_count)
        legs, width, n = len(self.legs), kin.max_leg_joints, kin.n_joints
        where = background_kernels.layout(legs, width, n)
        self._out = np.zeros(where[-1].stop)
        self._views = (self._out[where[0]].reshape(legs, 3), self._out[where[2]], self._out[where[3]],
                       self._out[where[4]])
        jac = self._out[where[1]].reshape(legs, 3, width)
        self._leg_jacobians = tuple(jac[i, :, :len(s)] for i, s in enumerate(kin.slots))  # 3 x n_l each
        self._no_counts = np.empty(0)
        self._max_channel = int(self._channels.max())
        self.published: KinematicsTable = self._compute(self.transmissions.mid_rad.copy())

    @classmethod
    def from_config(cls, cfg: Robot3Config, *, max_force_n: float = MAX_FOOT_FORCE_N) -> BackgroundKinematics:
        return cls(cfg.robot, cfg.sim.pneumatics.stroke_margin, max_force_n=max_force_n)

    # ---- link thread ----------------------------------------------------------------------------
    def set_foot_forces(self, forces: Sequence[float] | Sequence[Sequence[float]] | Array) -> None:
        """The newest FOOT_FORCES (ground reaction per foot, body frame, N; flat x, y, z per leg
        or (legs, 3)): validated here (ValueError naming leg and component; the previous forces
        stay), used from the next `step` on. One store of an immutable tuple."""
        self._forces = self.feedforward.validate(forces)

    def clear_foot_forces(self) -> None:
        """No feed-forward from the next step on (safe state, link lost)."""
        self._forces = self.feedforward.zero

    @property
    def foot_forces(self) -> tuple[float, ...]:
        return self._forces

    # ---- the background step (link thread / lockstep loop, once per PWM period) ----------------
    def angles(self, raw_counts: Sequence[int] | npt.NDArray[np.integer]) -> Array:
        """Config-order joint angles (rad) from a raw ADC frame (indexed by channel), as the
        spring law maps the pots (counts 0..full span min_rad..max_rad)."""
        raw = np.asarray(raw_counts, dtype=np.float64)
        result: Array = self._min_rad + raw[self._channels] * self._rad_per_count
        return result

    def step(self, raw_counts: Sequence[int] | npt.NDArray[np.integer]) -> KinematicsTable:
        """Recompute everything at the pots' angles and publish it (one store). Not real-time
        in the strict sense, but bounded: no I/O, no lock, a fixed amount of numpy work."""
        table = self.table_for(raw_counts)
        self.install(table)
        return table

    def step_angles(self, q: npt.ArrayLike) -> KinematicsTable:
        """`step` from config-order joint angles (rad) instead of pot counts."""
        table = self.table_at(q)
        self.install(table)
        return table

    def table_for(self, raw_counts: Sequence[int] | npt.NDArray[np.integer]) -> KinematicsTable:
        """The next table at the pots' angles, not yet published (`install`); `angles` is
        computed inside the compiled step."""
        counts = np.asarray(raw_counts, dtype=np.float64)
        if counts.ndim != 1 or counts.shape[0] <= self._max_channel:
            return self.table_at(self.angles(raw_counts))  # numpy's own error, as before
        self._seq += 1
        return self._compute(np.empty(self.kinematics.n_joints), counts)

    def table_at(self, q: npt.ArrayLike) -> KinematicsTable:
        angles = np.array(q, dtype=np.float64)  # a copy: the step must not write the caller's
        if angles.shape != (self.kinematics.n_joints,):
            raise ValueError(f"q must have {self.kinematics.n_joints} angles, got shape {angles.shape}")
        self._seq += 1
        return self._compute(angles)

    def install(self, table: KinematicsTable) -> None:
        """The one store the tick sees. Real-time."""
        self.published = table

    def _compute(self, q: Array, counts: Array | None = None) -> KinematicsTable:
        """The table at `q` (with `counts`, the raw ADC frame as float64: at the angles its pots
        read, written into `q`): one compiled call (`background_kernels.step`, the bits of
        `angles`, `LegKinematics.solve`, `Transmissions.moment_arm_and_slope` and
        `FootForceFeedforward.torques`), its outputs copied out as tuples."""
        forces = self._forces  # one read: a whole tuple, whatever the link thread does meanwhile
        background_kernels.step(self._no_counts if counts is None else counts, q, self._chain,
                                self._geom, self._linkage, self._scalars,
                                np.array(forces, dtype=np.float64), self._out)
        feet, arm, slope, tau = self._views
        jacobians: tuple[Rows, ...] = tuple([tuple(map(tuple, rows.tolist()))  # type: ignore[misc]
                                             for rows in self._leg_jacobians])
        return KinematicsTable(
            seq=self._seq,
            q=tuple(q.tolist()),
            feet=tuple(map(tuple, feet.tolist())),  # 3 per leg
            jacobians=jacobians,
            moment_arm=tuple(arm.tolist()),
            moment_arm_slope=tuple(slope.tolist()),
            forces=forces,
            tau_ff=tuple(tau.tolist()),
        )

    # ---- the tick (real-time: one attribute read, tuple indexing, float arithmetic) -------------
    def moment_arm(self, joint: int, q: float) -> float:
        """r(q) of joint `joint` (m), `SpringLaw`'s `moment_arm(joint, q)`: the published r at
        the table's angle, corrected to first order to the tick's (newer) angle `q`. No numpy,
        no trigonometry; at the table's angle it is the linkage's r exactly."""
        t = self.published
        return t.moment_arm[joint] + t.moment_arm_slope[joint] * (q - t.q[joint])

    def tau_ff(self, joint: int) -> float:
        """The published feed-forward torque of joint `joint` (N m)."""
        return self.published.tau_ff[joint]


# ---- micro-benchmark: python -m llc.control.background ----------------------------------------
def benchmark(repeats: int = 2000) -> dict[str, float]:
    from config import load_config

    cfg = load_config()
    bg = BackgroundKinematics.from_config(cfg)
    raw = [2048] * cfg.robot.adc.channels
    bg.set_foot_forces([0.0, 0.0, 22.0] * len(bg.legs))
    ns = time.perf_counter_ns
    steps: list[float] = []
    arms: list[float] = []
    joints = range(len(cfg.robot.joints))
    arm = bg.moment_arm
    for period in range(repeats):
        wobble = (period % 7) - 3
        for j, jc in enumerate(cfg.robot.joints):
            raw[jc.pot_channel] = 2048 + 40 * wobble + 10 * j
        t0 = ns()
        bg.step(raw)
        t1 = ns()
        for j in joints:
            arm(j, 0.5)
        t2 = ns()
        steps.append((t1 - t0) / 1e3)
        arms.append((t2 - t1) / 1e3 / len(joints))
    return {"step_us_median": statistics.median(steps), "step_us_p99": sorted(steps)[int(0.99 * len(steps))],
            "moment_arm_us_median": statistics.median(arms)}


def main() -> None:
    r = benchmark()
    print(f"BackgroundKinematics.step: median {r['step_us_median']:.1f} us per step "
          f"(p99 {r['step_us_p99']:.1f} us; once per 12.5 ms PWM period at 80 Hz); "
          f"moment_arm in the tick: median {r['moment_arm_us_median']:.3f} us per call")


if __name__ == "__main__":
    main()
