"""Rigid-body mechanics of Robot 3 in MuJoCo: the MJCF is generated from the config's joint table.

`build_mjcf(robot, options)` writes the model (joint names, order and ranges come from
`config/robot3.toml`, so they live in one place); `Mechanics` wraps it in a deterministic,
fixed-step simulation that takes 24 joint torques (config order) per step and reports joint
angles, the body pose in the contract's frame (+x forward, +y left, +z up, world), foot contact
forces and contacts. Every dimension is documented in docs/ROBOT.md.

No I/O and no randomness in `step`; `reset(seed)` is the only place a seed is used (an optional
joint-angle perturbation, off by default).
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass
from typing import Any

# No OpenGL: the plant never renders. Importing mujoco otherwise loads its GL backend, whose
# glfw binding starts a Python subprocess to query library versions: 0.1 s of every plant's
# start-up, and a process per start (22 of them in one test suite). A user's MUJOCO_GL wins.
os.environ.setdefault("MUJOCO_GL", "disable")

import mujoco  # after MUJOCO_GL, which it reads at import
import numpy as np
import numpy.typing as npt
from numba import njit

from config import numba_cache
from config.schema import Robot3Config, RobotConfig
from kinematics.geometry import FEMUR_OFFSET_RAD as FEMUR_OFFSET_RAD
from kinematics.geometry import FOOT_RADIUS_M as FOOT_RADIUS_M
from kinematics.geometry import JOINT_KINDS as JOINT_KINDS
from kinematics.geometry import LEG_GEOMETRY as LEG_GEOMETRY
from kinematics.geometry import STAND_DEPTH_M as STAND_DEPTH_M
from kinematics.geometry import LegGeometry as LegGeometry
from kinematics.geometry import joint_axis, leg_joints
from kinematics.geometry import standing_angle as standing_angle

numba_cache.install()  # before the kernels below are decorated: where their machine code is kept

FloatArray = npt.NDArray[np.float64]

# The leg geometry, joint kinds and axes and the standing pose live in kinematics.geometry (shared
# with the controllers; no MuJoCo there); the names above are re-exported as this module's.
IN = 0.0254  # one inch in metres
TOTAL_MASS_KG = 13.6  # 30 lb (seed chapter 1)
BODY_LENGTH_M = 0.762  # 30 in (seed chapter 1)
BODY_WIDTH_M = 0.152  # 6 in (this project's estimate, docs/ROBOT.md)
BODY_HEIGHT_M = 0.076  # 3 in
FOOT_FRICTION = 1.0
FOOT_KG = 0.02  # part of tibia_kg
LEGS_KG = 2 * sum(g.coxa_kg + g.femur_kg + g.tibia_kg for g in LEG_GEOMETRY.values())
BODY_KG = TOTAL_MASS_KG - LEGS_KG
ARMATURE = 0.002  # kg m^2 reflected inertia per joint (cylinder rod and piston; keeps 1 kHz stable)


@dataclass(frozen=True)
class Shove:
    """A force on the body's centre, world frame, from `time_s` for `duration_s`."""

    time_s: float
    force_n: tuple[float, float, float]
    duration_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_s) and self.time_s >= 0.0):
            raise ValueError(f"shove time_s must be finite and >= 0, got {self.time_s}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"shove duration_s must be finite and > 0, got {self.duration_s}")
        if len(self.force_n) != 3 or not all(math.isfinite(f) for f in self.force_n):
            raise ValueError(f"shove force_n must be three finite numbers, got {self.force_n}")


@dataclass(frozen=True)
class MechanicsOptions:
    """Scenario options of the mechanics model (all validated on construction).

    suspended: the body is fixed in the air at `suspend_height_m` (air-walking; no free joint).
    payload_kg: a mass hanging `payload_drop_m` below the body on four cables (push-ups); 0 = none.
    shoves: (time_s, (fx, fy, fz) N, duration_s) forces on the body, world frame.
    terrain_steps: (x_m, height_m) pairs: from x_m forward the ground is height_m high (until
        the next step); x strictly increasing, heights >= 0.
    timestep_s: the fixed mechanics step (1 kHz default).
    joint_damping: passive viscous damping of every joint, N m s/rad.
    initial_noise_rad: spread (uniform, +-) of the standing pose's joint angles, drawn from the
        reset seed; 0 = the exact standing pose.
    rest_s: before t = 0 the robot settles this long from the standing pose with no joint
        torque (valves vented), so a run starts at rest on the ground (stand-up scenarios); time
        then restarts at 0. 0 = start in the standing pose, feet just above the ground.
    """

    suspended: bool = False
    suspend_height_m: float = 0.40
    payload_kg: float = 0.0
    payload_drop_m: float = 0.05
    shoves: tuple[Shove | tuple[float, tuple[float, float, float], float], ...] = ()
    terrain_steps: tuple[tuple[float, float], ...] = ()
    timestep_s: float = 1e-3
    joint_damping: float = 0.0
    initial_noise_rad: float = 0.0
    rest_s: float = 0.0

    def __post_init__(self) -> None:
        def finite(name: str, value: float, low: float, strict: bool = False) -> None:
            ok = math.isfinite(value) and (value > low if strict else value >= low)
            if not ok:
                raise ValueError(f"{name} must be finite and {'>' if strict else '>='} {low}, got {value}")

        finite("suspend_height_m", self.suspend_height_m, 0.0, strict=True)
        finite("payload_kg", self.payload_kg, 0.0)
        finite("payload_drop_m", self.payload_drop_m, 0.0, strict=True)
        finite("timestep_s", self.timestep_s, 0.0, strict=True)
        if self.timestep_s > 0.01:
            raise ValueError(f"timestep_s must be <= 0.01 s, got {self.timestep_s}")
        finite("joint_damping", self.joint_damping, 0.0)
        finite("initial_noise_rad", self.initial_noise_rad, 0.0)
        finite("rest_s", self.rest_s, 0.0)
        if self.rest_s > 60.0:
            raise ValueError(f"rest_s must be <= 60 s, got {self.rest_s}")
        if self.suspended and self.payload_kg > 0.0:
            raise ValueError("payload_kg needs a free body: it cannot be combined with suspended")
        object.__setattr__(self, "shoves", tuple(_as_shove(s) for s in self.shoves))
        xs = [float(x) for x, _ in self.terrain_steps]
        for x, h in self.terrain_steps:
            finite("terrain step x_m", float(x), -math.inf)
            finite("terrain step height_m", float(h), 0.0)
        if any(b <= a for a, b in itertools.pairwise(xs)):
            raise ValueError(f"terrain_steps x_m must be strictly increasing, got {xs}")

    @property
    def shove_list(self) -> tuple[Shove, ...]:
        return tuple(s for s in self.shoves if isinstance(s, Shove))


def _as_shove(item: Shove | tuple[float, tuple[float, float, float], float]) -> Shove:
    if isinstance(item, Shove):
        return item
    time_s, force, duration_s = item
    fx, fy, fz = (float(f) for f in force)
    return Shove(float(time_s), (fx, fy, fz), float(duration_s))


def mj_joint_name(config_name: str) -> str:
    """Config joint "L1.bc_gamma" -> MJCF joint "L1_bc_gamma"."""
    return config_name.replace(".", "_")


_leg_joints = leg_joints  # the name this module has always used


def _axis(kind: str, side: float) -> str:
    """Joint axis in the segment's frame as MJCF text (`kinematics.geometry.joint_axis`)."""
    return " ".join(f"{a:g}" for a in joint_axis(kind, side))


def build_mjcf(robot: RobotConfig, options: MechanicsOptions) -> str:
    """The MJCF text of Robot 3 for `robot`'s joint table and `options`."""
    ranges = {j.name: (j.min_rad, j.max_rad) for j in robot.joints}
    ts = options.timestep_s
    lines = [
        '<mujoco model="robot3">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{ts!r}" integrator="implicitfast" gravity="0 0 -9.81"'
        ' cone="elliptic" impratio="10" jacobian="sparse"/>',
        "  <default>",
        f'    <joint type="hinge" damping="{options.joint_damping!r}" armature="{ARMATURE!r}"'
        ' limited="true"/>',
        '    <geom contype="0" conaffinity="0" group="1"/>',
        "  </default>",
        "  <worldbody>",
        '    <light pos="0 0 3" dir="0 0 -1"/>',
        '    <geom name="ground" type="plane" size="0 0 1" contype="1" conaffinity="1" group="0"'
        f' friction="{FOOT_FRICTION} 0.005 0.0001"/>',
    ]
    steps = sorted(options.terrain_steps)
    for i, (x, h) in enumerate(steps):
        if h <= 0.0:
            continue
        x_end = steps[i + 1][0] if i + 1 < len(steps) else x + 20.0
        cx, hx = (x + x_end) / 2, (x_end - x) / 2
        lines.append(
            f'    <geom name="step{i}" type="box" pos="{cx!r} 0 {h / 2!r}" size="{hx!r} 5 {h / 2!r}"'
            f' contype="1" conaffinity="1" group="0" friction="{FOOT_FRICTION} 0.005 0.0001"/>'
        )
    z0 = options.suspend_height_m if options.suspended else STAND_DEPTH_M + FOOT_RADIUS_M + 0.005
    lines.append(f'    <body name="torso" pos="0 0 {z0!r}">')
    if not options.suspended:
        lines.append('      <freejoint name="root"/>')
    bl, bw, bh = BODY_LENGTH_M / 2, BODY_WIDTH_M / 2, BODY_HEIGHT_M / 2
    lines.append(
        f'      <geom name="torso" type="box" size="{bl!r} {bw!r} {bh!r}" mass="{BODY_KG!r}"'
        ' contype="1" conaffinity="0" group="1"/>'
    )
    for k, (cx, cy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        lines.append(f'      <site name="cable{k}" pos="{cx * 0.1!r} {cy * 0.05!r} {-bh!r}" size="0.005"/>')
    for leg, kinds in _leg_joints(robot):
        side = 1.0 if leg[0] == "L" else -1.0
        g = LEG_GEOMETRY[int(leg[1])]
        sy = side * g.shoulder_y_m
        lines.append(f'      <body name="{leg}_coxa" pos="{g.shoulder_x_m!r} {sy!r} 0">')
        for kind in kinds:
            lo, hi = ranges[f"{leg}.{kind}"]
            name = mj_joint_name(f"{leg}.{kind}")
            if kind == "ctf":
                lines.append(
                    f'        <geom type="capsule" fromto="0 0 0 0 0 {-g.coxa_m!r}" size="0.015"'
                    f' mass="{g.coxa_kg!r}"/>'
                )
                half = -side * FEMUR_OFFSET_RAD / 2
                lines.append(
                    f'        <body name="{leg}_femur" pos="0 0 {-g.coxa_m!r}"'
                    f' quat="{math.cos(half)!r} {math.sin(half)!r} 0 0">'
                )
            elif kind == "ft":
                lines.append(
                    f'          <geom type="capsule" fromto="0 0 0 0 {side * g.femur_m!r} 0" size="0.012"'
                    f' mass="{g.femur_kg!r}"/>'
                )
                lines.append(f'          <body name="{leg}_tibia" pos="0 {side * g.femur_m!r} 0">')
            indent = {"ctf": "          ", "ft": "            "}.get(kind, "        ")
            lines.append(
                f'{indent}<joint name="{name}" axis="{_axis(kind, side)}" range="{lo!r} {hi!r}"/>'
            )
        ty = side * g.tibia_m
        lines += [
            f'            <geom type="capsule" fromto="0 0 0 0 {ty!r} 0" size="0.010"'
            f' mass="{g.tibia_kg - FOOT_KG!r}"/>',
            f'            <geom name="{leg}_foot" type="sphere" pos="0 {ty!r} 0" size="{FOOT_RADIUS_M!r}"'
            f' mass="{FOOT_KG!r}" contype="1" conaffinity="0" group="1"'
            f' friction="{FOOT_FRICTION} 0.005 0.0001"/>',
            f'            <site name="{leg}_foot" pos="0 {ty!r} 0" size="0.005"/>',
            "          </body>",
            "        </body>",
            "      </body>",
        ]
    lines.append("    </body>")
    tendons: list[str] = []
    if options.payload_kg > 0.0:
        pz = z0 - bh - options.payload_drop_m
        lines += [
            f'    <body name="payload" pos="0 0 {pz!r}">',
            '      <freejoint name="payload_root"/>',
            f'      <geom name="payload" type="sphere" size="0.04" mass="{options.payload_kg!r}"/>',
            '      <site name="payload" pos="0 0 0" size="0.005"/>',
            "    </body>",
        ]
        length = math.hypot(math.hypot(0.1, 0.05), options.payload_drop_m)
        tendons.append("  <tendon>")
        for k in range(4):
            tendons += [
                f'    <spatial name="cable{k}" range="0 {length!r}" limited="true" damping="5">',
                f'      <site site="cable{k}"/>',
                '      <site site="payload"/>',
                "    </spatial>",
            ]
        tendons.append("  </tendon>")
    lines.append("  </worldbody>")
    lines += tendons
    lines.append("  <actuator>")
    for joint in robot.joints:
        n = mj_joint_name(joint.name)
        lines.append(f'    <motor name="{n}" joint="{n}" gear="1"/>')
    lines.append("  </actuator>")
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"


def _rpy(quat_wxyz: FloatArray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (Z-Y-X Tait-Bryan, world axes) of a unit quaternion."""
    w, x, y, z = quat_wxyz.tolist()
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


_LEG_AXES = np.array([1, 0, 2])  # leg (outward, forward, up) from the coxa's (y, x, z)
_OBJ_BODY = mujoco.mjtObj.mjOBJ_BODY  # (an enum attribute read costs more than the call's rest)


def _as_slice(index: npt.NDArray[np.intp]) -> slice | npt.NDArray[np.intp]:
    """`index` as the slice that selects the same elements in the same order, if it is an
    evenly spaced increasing run (a view instead of a fancy index's gather); else itself."""
    if len(index) > 1:
        step = int(index[1] - index[0])
        if step > 0 and np.array_equal(np.diff(index), np.full(len(index) - 1, step)):
            return slice(int(index[0]), int(index[-1]) + 1, step)
    elif len(index) == 1:
        return slice(int(index[0]), int(index[0]) + 1)
    return index
_INTEGRATION_STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # what `mj_setState` needs to go on to the bit
# The settled state of `rest_s` per (MJCF, start pose, steps), for the whole process: a settle
# is a few thousand MuJoCo steps (~0.12 s) that every new plant of the same robot repeats to
# the bit (a test run builds hundreds, a bench ten). Oldest dropped past this many.
_RESTED: dict[tuple[str, bytes, int], FloatArray] = {}
_RESTED_KEPT = 32


class Mechanics:
    """Deterministic fixed-step rigid-body simulation of Robot 3 (joint order = config order)."""

    def __init__(self, robot: RobotConfig, options: MechanicsOptions | None = None) -> None:
        self.options = options if options is not None else MechanicsOptions()
        self.robot = robot
        self.mjcf = build_mjcf(robot, self.options)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.joint_names: tuple[str, ...] = tuple(j.name for j in robot.joints)
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, mj_joint_name(n)) for n in self.joint_names]
        self._qadr = np.array([m.jnt_qposadr[i] for i in ids], dtype=np.intp)
        self._vadr = np.array([m.jnt_dofadr[i] for i in ids], dtype=np.intp)
        self._torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
        self.leg_names: tuple[str, ...] = tuple(leg for leg, _ in _leg_joints(robot))
        obj = mujoco.mjtObj
        self._foot_geoms = [mujoco.mj_name2id(m, obj.mjOBJ_GEOM, f"{n}_foot") for n in self.leg_names]
        self._foot_of_geom = np.full(m.ngeom, -1, dtype=np.intp)
        self._foot_of_geom[self._foot_geoms] = np.arange(len(self._foot_geoms))
        self._foot_sites = [mujoco.mj_name2id(m, obj.mjOBJ_SITE, f"{n}_foot") for n in self.leg_names]
        self._tibia_bodies = np.array(
            [mujoco.mj_name2id(m, obj.mjOBJ_BODY, f"{n}_tibia") for n in self.leg_names], dtype=np.intp)
        self._coxa_bodies = np.array(
            [mujoco.mj_name2id(m, obj.mjOBJ_BODY, f"{n}_coxa") for n in self.leg_names], dtype=np.intp)
        # leg frame from the coxa body's (x, y, z): (outward = +-y, forward = x, up = z)
        self._leg_sign = np.array([[1.0 if n[0] == "L" else -1.0, 1.0, 1.0] for n in self.leg_names])
        shoves = self.options.shove_list
        self._shove_start = np.array([s.time_s for s in shoves], dtype=np.float64)
        self._shove_end = np.array([s.time_s + s.duration_s for s in shoves], dtype=np.float64)
        self._shove_force = np.array([s.force_n for s in shoves], dtype=np.float64).reshape(-1, 3)
        self._ray_groups = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
        self._force6 = np.zeros(6, dtype=np.float64)
        self._velocity6 = np.zeros(6, dtype=np.float64)
        # The tick path's views of MjData's arrays, taken once: each attribute read of MjData
        # makes a new numpy wrapper (~0.1 us), and the buffers live as long as `data` (reset
        # and mj_setState write into them, never reallocate). The gathers use a slice when the
        # addresses are evenly spaced (they are: the joints in MJCF order, the tibiae every
        # third body), a view and one copy instead of a fancy index.
        d = self.data
        self._ctrl, self._qpos, self._qvel = d.ctrl, d.qpos, d.qvel
        self._cfrc_ext, self._xmat, self._xpos, self._xquat = d.cfrc_ext, d.xmat, d.xpos, d.xquat
        self._qsel, self._vsel = _as_slice(self._qadr), _as_slice(self._vadr)
        self._tibia_sel = _as_slice(self._tibia_bodies)
        self._leg_rows = np.arange(len(self.leg_names), dtype=np.intp)  # of world forces, per leg
        self._n_joints = len(self.joint_names)
        self._tau_shape = (self._n_joints,)
        self._shoved = bool(self._shove_force.shape[0])
        # the legs as the compiled sensors take them (`sensor_kernels` LEG_* rows, a column per leg)
        self.leg_table: FloatArray = np.vstack((self._tibia_bodies, self._coxa_bodies,
                                                self._leg_sign.T)).astype(np.float64)
        self.seed = 0
        self.reset(0)
        self.leg_frame_forces()  # compile (or load numba's cache) here, not in a tick
        self.leg_frame_forces(self.foot_forces())  # (both argument types)

    @classmethod
    def from_config(
        cls, cfg: Robot3Config | RobotConfig, options: MechanicsOptions | None = None
    ) -> Mechanics:
        """Build from a whole config or its `robot` section."""
        robot = cfg.robot if isinstance(cfg, Robot3Config) else cfg
        return cls(robot, options)

    # -- state -----------------------------------------------------------------------------------

    @property
    def timestep_s(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def steps(self) -> int:
        return self._steps

    def standing_pose(self) -> FloatArray:
        """The default standing joint angles (config order), clipped to the joint ranges."""
        q = np.array([standing_angle(j.leg, j.name.partition(".")[2]) for j in self.robot.joints])
        lo = np.array([j.min_rad for j in self.robot.joints])
        hi = np.array([j.max_rad for j in self.robot.joints])
        return np.asarray(np.clip(q, lo, hi), dtype=np.float64)

    def reset(self, seed: int = 0) -> None:
        """Back to t = 0 in the standing pose (feet just above the ground; perturbed by
        `initial_noise_rad` drawn from `seed`), or, with `rest_s`, lying where that pose
        settles unpowered."""
        self.seed = int(seed)
        mujoco.mj_resetData(self.model, self.data)
        q = self.standing_pose()
        if self.options.initial_noise_rad > 0.0:
            rng = np.random.default_rng(self.seed)
            q = q + rng.uniform(-self.options.initial_noise_rad, self.options.initial_noise_rad, q.shape)
        self.data.qpos[self._qadr] = q
        self._steps = 0
        mujoco.mj_forward(self.model, self.data)
        if self.options.rest_s > 0.0:  # lie down unpowered, then restart the clock at rest
            steps = round(self.options.rest_s / self.timestep_s)
            key = (self.mjcf, q.tobytes(), steps)  # everything the settle depends on
            rested = _RESTED.get(key)
            if rested is None:
                self.data.ctrl[:] = 0.0
                for _ in range(steps):
                    mujoco.mj_step(self.model, self.data)
                self.data.time = 0.0
                self.data.qvel[:] = 0.0
                rested = np.empty(mujoco.mj_stateSize(self.model, _INTEGRATION_STATE))
                mujoco.mj_getState(self.model, self.data, rested, _INTEGRATION_STATE)
                if len(_RESTED) >= _RESTED_KEPT:
                    del _RESTED[next(iter(_RESTED))]
                _RESTED[key] = rested
            else:  # the same settle again (a few thousand steps): its end state, to the bit
                mujoco.mj_setState(self.model, self.data, rested, _INTEGRATION_STATE)
            mujoco.mj_forward(self.model, self.data)

    def step(self, joint_torques: npt.ArrayLike, dt: float | None = None) -> None:
        """Advance one mechanics step (or `dt`, a whole number of steps) with the joint torques
        (N m, config order) held."""
        if (dt is None and not self._shoved and type(joint_torques) is np.ndarray
                and joint_torques.shape == self._tau_shape):
            # the plant's step (its own array, once a millisecond): no conversion, no loop, no
            # shove to look up (the general path below costs it a third of a microsecond more)
            self._ctrl[:] = joint_torques
            mujoco.mj_step(self.model, self.data)
            self._steps += 1
            return
        n = 1
        if dt is not None:
            ratio = dt / self.timestep_s
            n = round(ratio)
            if n < 1 or abs(ratio - n) > 1e-6 * max(1.0, ratio):
                raise ValueError(f"dt {dt} is not a whole number of {self.timestep_s} s steps")
        tau = np.asarray(joint_torques, dtype=np.float64)
        if tau.shape != self._tau_shape:
            raise ValueError(f"joint_torques must have shape ({self._n_joints},), got {tau.shape}")
        self._ctrl[:] = tau
        model, data = self.model, self.data
        for _ in range(n):
            if self._shoved:
                t = data.time + 1e-9
                active = (self._shove_start <= t) & (t < self._shove_end)
                data.xfrc_applied[self._torso, :3] = self._shove_force[active].sum(axis=0)
            mujoco.mj_step(model, data)
            self._steps += 1

    # -- outputs -----------------------------------------------------------------------------------

    def joint_angles(self) -> FloatArray:
        """A new array (the caller keeps it), config order."""
        result: FloatArray = self._qpos[self._qsel].copy()
        return result

    def joint_velocities(self) -> FloatArray:
        """A new array (the caller keeps it), config order."""
        result: FloatArray = self._qvel[self._vsel].copy()
        return result

    def joint_state(self) -> tuple[FloatArray, FloatArray]:
        """(joint_angles(), joint_velocities()) in one call (the plant's, once a step)."""
        q: FloatArray = self._qpos[self._qsel].copy()
        qd: FloatArray = self._qvel[self._vsel].copy()
        return q, qd

    def joint_state_into(self, q: FloatArray, qd: FloatArray) -> None:
        """`joint_state` into the caller's arrays (no allocation)."""
        q[:] = self._qpos[self._qsel]
        qd[:] = self._qvel[self._vsel]

    def joint_state_views(self) -> tuple[FloatArray, FloatArray] | None:
        """The joint angles and velocities (config order) as views of MjData's own arrays,
        which every step, reset and settle write in place (the buffers live as long as `data`):
        always what `joint_state` would copy, without a copy a step (the plant's). None unless
        the joints' addresses are one contiguous run in both (a gather is a copy)."""
        if not all(isinstance(s, slice) and s.step == 1 for s in (self._qsel, self._vsel)):
            return None
        return self._qpos[self._qsel], self._qvel[self._vsel]

    def contact_forces(self) -> FloatArray:
        """MuJoCo's `cfrc_ext` (every body's external force, (nbody, 6): torque, then force),
        brought up to date (`mj_rnePostConstraint`, see `foot_forces`): the array itself, valid
        until the next step; the compiled sensors read the tibiae's rows of it."""
        mujoco.mj_rnePostConstraint(self.model, self.data)
        cfrc: FloatArray = self._cfrc_ext
        return cfrc

    def body_pose(self) -> tuple[float, float, float, float, float, float]:
        """(x, y, z, roll, pitch, yaw) of the body centre in the world (+x forward, +y left, +z up)."""
        x, y, z = self._xpos[self._torso].tolist()
        return (x, y, z, *_rpy(self._xquat[self._torso]))

    def body_velocity(self) -> FloatArray:
        """(vx, vy, vz, wx, wy, wz) of the body centre, world frame."""
        res = self._velocity6  # MuJoCo's (angular, linear) order, scratch
        mujoco.mj_objectVelocity(self.model, self.data, _OBJ_BODY, self._torso, res, 0)
        return np.concatenate((res[3:], res[:3]))

    def body_velocity_mujoco(self) -> FloatArray:
        """`body_velocity` in MuJoCo's order (wx, wy, wz, vx, vy, vz), in a scratch array of this
        object's, valid until the next call (the truth row reorders it: no allocation)."""
        res = self._velocity6
        mujoco.mj_objectVelocity(self.model, self.data, _OBJ_BODY, self._torso, res, 0)
        return res

    def foot_positions(self) -> FloatArray:
        """(6, 3) foot centres in the world, leg order of the config (L1, R1, L2, R2, L3, R3)."""
        return np.array(self.data.site_xpos[self._foot_sites], dtype=np.float64)

    def foot_forces(self) -> FloatArray:
        """(6, 3) total contact force on each foot (what the ground pushes with), world frame, N.

        From MuJoCo's per-body external force (`cfrc_ext`, which `mj_rnePostConstraint` fills
        from the contact forces): only the feet touch anything and each foot is part of its
        tibia body, so the tibia's external force is the foot's contact force. One C call and
        one index: 3.4 us standing, against 14 us for a Python loop over the contacts
        (`tests/test_mechanics.py` checks it against `mj_contactForce`). Not in `step`:
        MuJoCo computes it only when asked, and the trajectory does not depend on it."""
        mujoco.mj_rnePostConstraint(self.model, self.data)
        result: FloatArray = self._cfrc_ext[self._tibia_sel, 3:].copy()
        return result

    def leg_frame_forces(self, world: FloatArray | None = None) -> FloatArray:
        """(6, 3) foot forces (N) in each leg's own frame, where its strain gages sit.

        The leg frame is fixed to the coxa (the segment after the body-coxa joints, in which
        the CTF and FT axes are fixed, so the femur and tibia move in one plane of it): fx
        outward along the leg plane's horizontal, fy forward out of the leg plane, fz up the
        coxa. At zero body-coxa angles on a level body it is the body frame with x and y
        swapped (and y mirrored on the right); as the coxa and the body turn it turns with
        them, as gages on the leg would. `world`: the world-frame forces if already read."""
        result: FloatArray = np.empty((len(self._coxa_bodies), 3))
        # R^T f per leg (no np.matmul: BLAS's worker thread would spin on the other core, which
        # cost the writer processes a fifth of their CPU), compiled: 14 -> 2 us. Without
        # `world`, straight from MuJoCo's cfrc_ext rows (`foot_forces` without its copy)
        if world is None:
            mujoco.mj_rnePostConstraint(self.model, self.data)
            f, rows, column = self._cfrc_ext, self._tibia_bodies, 3
        else:
            f, rows, column = np.ascontiguousarray(world, dtype=np.float64), self._leg_rows, 0
        _leg_frame(f, rows, column, self._xmat, self._coxa_bodies, self._leg_sign, result)
        return result

    def contacts(self) -> npt.NDArray[np.bool_]:
        """(6,) whether each foot touches the ground or a terrain step."""
        touch: npt.NDArray[np.bool_] = self.contacts_into(np.zeros(len(self._foot_geoms))) != 0.0
        return touch

    def contacts_into(self, out: FloatArray) -> FloatArray:
        """`contacts` as 1.0 (touches) or 0.0 per foot into `out` (a float64 view: the truth
        row's columns, no allocation). Compiled (`_touching`): the contact list's three arrays
        are a third of a Python loop over them as lists (4.3 us with six contacts)."""
        con = self.data.contact
        _touching(con.dist, con.geom1, con.geom2, self._foot_of_geom, out)
        return out

    def ground_height(self, x: float, y: float = 0.0) -> float:
        """Height of the ground or terrain at (x, y), by a ray from above (robot geoms ignored)."""
        geomid = np.zeros(1, dtype=np.int32)
        start = np.array([x, y, 10.0], dtype=np.float64)
        down = np.array([0.0, 0.0, -1.0], dtype=np.float64)
        dist = mujoco.mj_ray(self.model, self.data, start, down, self._ray_groups, 1, -1, geomid)
        return 10.0 - float(dist) if dist >= 0 else -math.inf

    def total_mass_kg(self) -> float:
        """Robot mass (payload excluded)."""
        m = self.model
        root = m.body_rootid
        return float(sum(m.body_mass[b] for b in range(m.nbody) if root[b] == self._torso))

    def info(self) -> dict[str, Any]:
        return {"nq": int(self.model.nq), "nv": int(self.model.nv), "timestep_s": self.timestep_s}


# explicit types, layout "A": MuJoCo's contact fields are strided views of its struct array
# (contiguous only for zero or one contact), so one signature covers every contact count
@njit("void(float64[:], int32[:], int32[:], intp[:], float64[:])", cache=True)
def _touching(dist, geom1, geom2, foot_of_geom, out):  # type: ignore[no-untyped-def]
    """out[leg] = 1.0 if some contact of leg's foot geom is within 1e-4 m (penetrating or
    about to touch), else 0.0; geoms that are no foot map to -1 in `foot_of_geom`."""
    out[:] = 0.0
    for c in range(dist.shape[0]):
        if dist[c] <= 1e-4:
            for g in (geom1[c], geom2[c]):
                leg = foot_of_geom[g]
                if leg >= 0:
                    out[leg] = 1.0


@njit(cache=True)
def _leg_frame(f, rows, column, xmat, bodies, sign, out):  # type: ignore[no-untyped-def]
    """out[l, i] = (R_l^T f_l)[axes[i]] * sign[l, i], R_l the coxa body's rotation (`xmat`
    rows, the axes as columns), axes = _LEG_AXES (a constant of the compiled code), f_l =
    f[rows[l], column:column + 3] (the world forces, or cfrc_ext's force part): the sum over
    the three world components in order, as numpy's reduction over that axis adds them, so
    the same bits as the broadcast form it replaces."""
    axes = _LEG_AXES
    for leg in range(bodies.shape[0]):
        b, r = bodies[leg], rows[leg]
        fx, fy, fz = f[r, column], f[r, column + 1], f[r, column + 2]
        for i in range(3):
            k = axes[i]
            c = fx * xmat[b, k] + fy * xmat[b, 3 + k] + fz * xmat[b, 6 + k]
            out[leg, i] = c * sign[leg, i]
