"""`sim`: the virtual Robot 3 behind the HAL — MuJoCo mechanics, pneumatics and sensors, in
lockstep with the scheduler's ticks.

Multi-rate: the valves and the air follow every tick (`Pneumatics.set_valves` at each write,
APT changes resolved to the tick inside `advance`); the rigid body steps at `sim.mechanics_hz`
(1 kHz: every 8 ticks at 8 kHz) with the joint torques the air produced over the step before
(explicit coupling: the torque of step s is applied over step s + 1). Sensors are sampled at
the tick the scheduler reads them, from the newest mechanics state.

Tick semantics as the `rig` backend: `write_outputs(k, mask)` is the commanded valve state
from the start of tick k; `read_channels(k, ...)` samples at tick k; ticks never go back. Not
real-time in the hardware sense (a mechanics step costs tens of µs), but nothing here does I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from config.schema import Robot3Config
from hal.errors import HalError
from hal.simulated import PlantHal
from sim_backend import sensor_kernels, truth_kernels
from sim_backend.gyro import GyroModel
from sim_backend.mechanics import Mechanics, MechanicsOptions
from sim_backend.pneumatics import Pneumatics
from sim_backend.sensors import Sensors
from sim_backend.truth import TruthLayout, TruthRecorder

if TYPE_CHECKING:
    from mcaplog.writer import Attachment

TRUTH_SECONDS = 2.0  # the truth ring holds this much plant time for a consumer that lags
TRUTH_LAG_TICKS = 2  # the truth row this many ticks after the rigid-body step it follows


def mechanics_options(cfg: Robot3Config) -> MechanicsOptions:
    sim = cfg.sim
    shoves = tuple((t, (fx, fy, fz), d) for t, fx, fy, fz, d in sim.shoves)
    return MechanicsOptions(suspended=sim.suspended, payload_kg=sim.payload_kg, shoves=shoves,
                            terrain_steps=sim.terrain_steps, timestep_s=1.0 / sim.mechanics_hz,
                            joint_damping=sim.joint_damping, rest_s=sim.rest_s)


class SimHal(PlantHal):
    name = "sim"

    def __init__(self, cfg: Robot3Config) -> None:
        super().__init__(cfg)
        if cfg.llc.tick_hz % cfg.sim.mechanics_hz:
            raise HalError(f"sim: llc.tick_hz {cfg.llc.tick_hz} is not a multiple of "
                           f"sim.mechanics_hz {cfg.sim.mechanics_hz}")
        self.cfg = cfg
        self.ticks_per_step = cfg.llc.tick_hz // cfg.sim.mechanics_hz
        self.spread = min(cfg.sim.spread_ticks, self.ticks_per_step - 1)
        self.mechanics = Mechanics.from_config(cfg, mechanics_options(cfg))
        self.pneumatics = Pneumatics.from_config(cfg)
        self.sensors = Sensors.from_config(cfg)
        self.gyro = GyroModel.for_config(cfg)  # None: no gyro (Robot 3 had none)
        if self.gyro is not None:
            self.sensors.attach(self.gyro.channel, self.gyro.value)
        self._strain = frozenset(ch for leg in cfg.robot.legs for ch in leg.strain_channels)
        # the plain channels' counts at the current mechanics state (`sensor_kernels`), taken
        # at the first read after each step: the channel table, the counts, and a memoryview of
        # them, which reads a count as an int as a list does, without a list of 42 new ints a
        # step (`tolist` cost more than the reads of a step together)
        self._channel_table = self.sensors.channel_table()
        self._count_array = np.zeros(self.sensors.n_channels, dtype=np.int64)
        self._counts = self._count_array.data
        hz = cfg.sim.truth_hz
        if 0 < hz < cfg.llc.pwm_hz:
            raise HalError(f"sim: sim.truth_hz {hz} is below llc.pwm_hz {cfg.llc.pwm_hz}; "
                           "the body pose is logged at least once per PWM period")
        layout = TruthLayout.for_robot(len(cfg.robot.joints), cfg.robot.valves, len(cfg.robot.legs))
        self.truth_recorder = TruthRecorder(layout, max(64, round(hz * TRUTH_SECONDS)))
        self._truth_every = cfg.sim.mechanics_hz // hz if hz else 0
        columns = self.truth_recorder.columns  # where `truth_kernels.truth_row` puts each field
        self._truth_starts = np.array([columns[f].start for f in truth_kernels.FIELDS], dtype=np.intp)
        self._contacts_column = columns["contacts"]
        self._reset()
        m = self.mechanics  # compile (or load numba's cache) here, not in a tick: a scratch row
        truth_kernels.truth_row(np.zeros(self.truth_recorder.layout.width), self._truth_starts, 0.0,
                                m._xpos, m._xquat, m._torso, m._velocity6, self.q, self.qd,
                                self.torques, self.pneumatics.p, self.pneumatics.p_atm, m._cfrc_ext,
                                m._tibia_bodies)

    def _reset(self) -> None:
        self.mechanics.reset(self.cfg.sim.seed)
        # the joint state of the newest step: updated in place at each step (copy to keep it);
        # MuJoCo's own arrays when it can give them in the config's order, else a copy a step
        views = self.mechanics.joint_state_views()
        self._copy_joints = views is None
        self.q, self.qd = self.mechanics.joint_state() if views is None else views
        self.pneumatics.reset(self.q)
        self.sensors.reset()
        if self.gyro is not None:
            self.gyro.reset()
        self.torques = np.zeros(len(self.q))  # from the air, for the next rigid-body step
        # the air's (force, torque) outputs, in turn: the newest torques, those of the step
        # pending and those applied over the step last taken (the truth row's) are alive at
        # once, and the oldest of the three is never needed again when the air advances (the
        # pending step and the truth row are always taken before it)
        self._air_out = tuple(np.zeros((2, len(self.q))) for _ in range(3))
        self._air_next = 0
        self.applied_torques = self.torques  # over the rigid-body step last taken
        self._feet: np.ndarray | None = None  # foot forces of the current step, read lazily
        self._leg_feet: np.ndarray | None = None  # the same in the leg frames
        self._leg_feet_rows: list[list[float]] | None = None  # the same as lists, for the sensors
        self._sensed = False  # `_counts` holds every channel at the current mechanics state (and
        # MuJoCo's contact forces are up to date: `_sense` took them)
        self.plant_tick = 0  # the air is at this tick; the rigid body too unless a step is pending
        self._pending: np.ndarray | None = None  # torques of a rigid-body step not yet taken
        self._pending_due = 0
        self._tick = 0  # the latest tick written or read
        self._due = 0  # the first tick at which `_advance` has something to do
        self._truth_at: int | None = None  # the tick at which the next truth row is taken
        self._mask = 0

    # ---- time -----------------------------------------------------------------------------
    def _advance(self, tick: int) -> None:
        """Bring the plant to `tick`: the air to the last mechanics boundary at or before it,
        the rigid body `sim.spread_ticks` after that boundary.

        Why spread: on the real-time clock the whole plant step (air ~55 µs, MuJoCo ~45 µs, foot
        forces ~20 µs) in one 125 µs tick makes that tick late; the air at the boundary and the
        rigid body a few ticks later each fit. The rigid body's step only needs the torque of
        the boundary before (explicit coupling), so deferring it changes nothing but when its
        result is seen: a sensor read in the `spread_ticks` after a boundary sees the body as it
        was one mechanics step earlier."""
        if tick < self._tick:
            raise HalError(f"sim: tick {tick} after tick {self._tick}")
        self._tick = tick
        if tick < self._due:  # most ticks: nothing of the plant's falls due (two calls a tick)
            return
        step = self.ticks_per_step
        while True:
            boundary = self.plant_tick + step  # where the next air step ends
            truth_at = self._truth_at
            # the truth row waits a few ticks after the rigid-body step (its own tick on the
            # real-time clock, ~80 us); nothing it reads changes before the next boundary
            if truth_at is not None and (tick >= truth_at or boundary <= tick):
                self._record_truth()
                self._truth_at = None
                continue
            pending = self._pending
            if pending is not None and (tick >= self._pending_due or boundary <= tick):
                m = self.mechanics
                m.step(pending)  # [plant_tick - step, plant_tick) with its torque
                self.applied_torques = pending
                self._pending = None
                if self._copy_joints:
                    m.joint_state_into(self.q, self.qd)
                self._feet = self._leg_feet = self._leg_feet_rows = None
                self._sensed = False
                if self.gyro is not None:
                    self.gyro.follow(m)
                if self._truth_every and m.steps % self._truth_every == 0:
                    lag = tick + TRUTH_LAG_TICKS
                    self._truth_at = lag if lag < boundary else boundary - 1
                continue
            if boundary > tick:  # nothing more is due: when something next is
                due = boundary
                if pending is not None and self._pending_due < due:
                    due = self._pending_due
                self._due = due if truth_at is None or due <= truth_at else truth_at
                return
            turn = self._air_next
            self._air_next = turn + 1 if turn < 2 else 0
            torques = self.pneumatics.advance(boundary, self.q, self.qd, self._air_out[turn])
            self._pending = self.torques  # the torque of the step before: explicit coupling
            self._pending_due = boundary + self.spread
            self.torques = torques
            self.plant_tick = boundary

    def foot_forces(self) -> np.ndarray:
        """(6, 3) N per foot, world frame (truth)."""
        if self._feet is None:
            self._feet = self.mechanics.foot_forces()
        return self._feet

    def leg_forces(self) -> np.ndarray:
        """(6, 3) N per foot in each leg's frame (`Mechanics.leg_frame_forces`): what the strain
        gages on the leg feel, turning with the coxa and the body."""
        if self._leg_feet is None:  # from the world forces if read, else from MuJoCo's directly
            self._leg_feet = self.mechanics.leg_frame_forces(self._feet)
        return self._leg_feet

    # ---- the HAL hooks ----------------------------------------------------------------------
    def _do_open(self) -> None:
        self._reset()
        if self._truth_every:
            self._record_truth()  # the state the run starts from

    def _do_close(self) -> None:
        pass

    def _do_write(self, tick: int, mask: int) -> None:
        if self._tick <= tick < self._due:  # `_advance` with nothing due, inline (every tick)
            self._tick = tick
        else:
            if tick == -1:  # the safe state: at the latest tick seen (never on the fast path)
                tick = self._tick
            self._advance(tick)
        if mask != self._mask:
            self._mask = mask
            self.pneumatics.set_valves(tick, mask)

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        if self._tick <= tick < self._due:  # as in `_do_write`
            self._tick = tick
        else:
            self._advance(tick)
        # plain channels (the default) read the state alone: all taken at the first read of a
        # step (`_sense`); a read is then a list lookup per channel
        if not (self._sensed and self.sensors.all_plain) and not self._sense():
            self._sample_each(tick, channels, out)
            return
        counts = self._counts
        for ch in channels:
            out[ch] = counts[ch]

    def _sense(self) -> bool:
        """`_counts` of every channel at the current mechanics state, if every channel is plain
        (else False: `_sample_each`). One call a step whatever is read: the strain gages need
        MuJoCo's contact forces (`Mechanics.contact_forces`, ~1.5 us), which a step without a
        strain read (a fifth of them in the walk) would not, but taking the pots alone first
        and the gages at a later read cost a second call in two steps of five, more."""
        if not self.sensors.all_plain:
            return False
        m = self.mechanics
        if not sensor_kernels.plain_counts(self.q, m.contact_forces(), m._xmat, m.leg_table,
                                           self._channel_table, self.sensors.max_count,
                                           self._count_array):
            return False  # a value that is not finite: `Sensors.sample` says so
        self._sensed = True  # `_counts` is read only now (a failed call rewrites part of it)
        return True

    def _sample_each(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        """Channel by channel (`Sensors.sample`): a filter, noise or a fault on some channel."""
        sample, q = self.sensors.sample, self.q
        # only the strain channels need the foot forces, which cost MuJoCo tens of µs to read;
        # as lists (one conversion a step): a sample unpacks its leg's row 40 times faster
        feet = _NO_FEET
        if not self._strain.isdisjoint(channels):
            if self._leg_feet_rows is None:
                self._leg_feet_rows = self.leg_forces().tolist()
            feet = self._leg_feet_rows
        for ch in channels:
            out[ch] = sample(tick, ch, q, feet)

    # ---- truth (not the tick path) ------------------------------------------------------------
    def body_pose(self) -> tuple[float, float, float, float, float, float]:
        return self.mechanics.body_pose()

    def truth(self) -> dict[str, object]:
        """What the plant is really doing now, for the log and tools; not the tick path."""
        return {
            "tick": self.plant_tick,
            "body_pose": self.mechanics.body_pose(),
            "joint_angles_rad": self.q.tolist(),
            "joint_velocities_rad_s": self.qd.tolist(),
            "chamber_pressures_pa": self.pneumatics.chamber_pressures_pa().tolist(),
            "joint_torques_nm": self.torques.tolist(),
            "foot_forces_n": self.foot_forces().tolist(),
            "contacts": self.mechanics.contacts().tolist(),
        }

    def _record_truth(self) -> None:
        """One truth row of the state at `plant_tick` (the air and the body both are there now):
        MuJoCo's body velocity and contact forces, then the row in one compiled call
        (`truth_kernels.truth_row`), then the contacts. The contact forces are brought up to
        date only if `_sense` has not done it at this state already (the row comes two ticks
        after the step, most steps' first read at the step's own tick): MuJoCo's pass over
        every body is a pure function of the state, the same bits a second time."""
        rec, m, air = self.truth_recorder, self.mechanics, self.pneumatics
        row = rec.row()
        cfrc = m._cfrc_ext if self._sensed else m.contact_forces()
        truth_kernels.truth_row(row, self._truth_starts, float(self.plant_tick), m._xpos, m._xquat,
                                m._torso, m.body_velocity_mujoco(), self.q, self.qd,
                                self.applied_torques, air.p, air.p_atm, cfrc, m._tibia_bodies)
        m.contacts_into(row[self._contacts_column])
        rec.commit()

    def attachments(self) -> list[Attachment]:
        """What a log of this plant should carry: the MJCF it ran and the strain calibration."""
        import json

        from mcaplog.writer import Attachment

        calib = {"strain_matrix": [list(r) for r in self.cfg.sim.sensors.strain_matrix],
                 "strain_full_scale_n": self.cfg.sim.sensors.strain_full_scale_n,
                 "frame": "leg (Mechanics.leg_frame_forces)"}
        return [Attachment("robot3.mjcf.xml", "application/xml", self.mechanics.mjcf.encode()),
                Attachment("strain_calibration.json", "application/json", json.dumps(calib).encode())]

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "mechanics_hz": self.cfg.sim.mechanics_hz,
                "suspended": self.cfg.sim.suspended, "payload_kg": self.cfg.sim.payload_kg}


_NO_FEET: list[list[float]] = [[0.0] * 3 for _ in range(6)]
