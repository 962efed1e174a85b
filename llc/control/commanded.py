"""`CommandedLaw`: the LLC's control law under HLC command, joint by joint.

Each joint is disabled, in open-loop duty mode (`llc.laws.OpenLoopDuty`: the newest
DUTY_CYCLES, exactly as before the position law existed) or in one of the position modes
(`llc.control.joint_law.SpringLaw`: JOINT_SETPOINTS, GAINS, feed-forward). The tick calls
`duty`, which dispatches on one tuple replaced whole. The link side publishes through
`publish` (open-loop duties) and `publish_position` (the position joints' commands), and
`publish_safe` takes everything to the safe state; it validates and computes, and hands the
tick prepared values to install — at once, or, in the LLC node, staged and adopted by the tick
whole at the start of a step (`llc.commits`), so a joint's law never sees half a hand-off.

Open-loop joints go through `OpenLoopDuty`, not through `SpringLaw`'s open-loop mode, on
purpose: `SpringLaw` faults a joint whose pot reads at a rail, and an open-loop sweep drives
joints onto their stops, where that reading is normal.

The background work (`llc.control.background.BackgroundKinematics`, stepped once per PWM
period by the link thread or the lockstep loop) supplies the spring law's moment arms r(q)
(a table lookup in the tick, no linkage geometry) and, for joints in position + feed-forward,
the posture controller's torque tau = -J^T F from the newest FOOT_FORCES (`set_foot_forces`),
added to GAINS' feed-forward.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from llc.commits import Stage, Staging
from llc.control.background import BackgroundKinematics
from llc.control.filters import LeadCompensator
from llc.control.joint_law import (
    MODE_DISABLED,
    MODE_POSITION,
    MODE_POSITION_FF,
    JointCommand,
    SpringLaw,
    disabled,
)
from llc.control.strain import LegLoadFeedback
from llc.control.tracking import SetpointTracking
from llc.control.valve_curve import ValveCurves, curves_from_config
from llc.frames import NAN
from llc.laws import Duty, OpenLoopDuty

if TYPE_CHECKING:
    from config.schema import Robot3Config

POSITION_MODES = (MODE_POSITION, MODE_POSITION_FF)


class CommandedLaw(Staging):
    def __init__(self, open_loop: OpenLoopDuty, spring: SpringLaw) -> None:
        self.open_loop = open_loop
        self.spring = spring
        self.joints = len(open_loop.valve_of_joint)
        self._positional: tuple[bool, ...] = (False,) * self.joints  # the tick's; replaced whole
        self.latest_positional = self._positional  # the link side's view (below)
        self.latest_commands = spring.commands
        self.lead: LeadCompensator | None = None  # the seed's lead compensation, per joint
        self.coactivation = [0.0] * self.joints  # % on both sides of a position joint
        self.background: BackgroundKinematics | None = None  # moment arms, J^T F
        self.tracking: SetpointTracking | None = None  # velocity feed-forward, integral action

    @classmethod
    def from_config(cls, cfg: Robot3Config, curves: ValveCurves | None = None) -> CommandedLaw:
        """The LLC's law; `curves`: the valve curves (None: those `llc.valve_curves` names,
        Eq. (21) if none; a ValveCurveError names a bad file)."""
        background = BackgroundKinematics.from_config(cfg)
        # the supply pressure the curves are normalised to: the plant's (100 psig by default)
        spring = SpringLaw.from_config(cfg, background.moment_arm, cfg.sim.pneumatics.supply_pa,
                                       curves if curves is not None else curves_from_config(cfg))
        spring.feedforward = background.tau_ff
        law = cls(OpenLoopDuty.from_config(cfg), spring)
        law.background = background
        law.lead = LeadCompensator(cfg.llc.pwm_hz, len(cfg.robot.joints))  # off for every joint
        spring.error_filter = law.lead.step
        # positive load feedback from the strain gages (seed 7.1.4): G_f 0 for every joint, so
        # the hook returns exactly 0.0 until PARAM_SET switches a joint on (`llc.params`)
        spring.load_feedback = LegLoadFeedback.from_config(cfg)
        # set-point tracking (velocity feed-forward, integral): off for every joint until
        # PARAM_SET sets a gain (`llc.params`)
        law.tracking = SetpointTracking(len(cfg.robot.joints), cfg.llc.pwm_hz)
        spring.tracking = law.tracking.torque
        return law

    # ---- the tick (real-time) --------------------------------------------------------------
    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        if self._positional[joint]:
            return self.spring.duty(joint, tick, period, raw)
        return self.open_loop.duty(joint, tick, period, raw)

    # ---- the link thread -------------------------------------------------------------------
    # What the tick reads changes through `hand_over` (`llc.commits.Staging`): at once, or staged
    # for the tick to adopt whole when the LLC node owns the law. The link side reads back its
    # own view, `latest_*`: the newest it handed over, adopted or not.
    def stage_through(self, stage: Stage | None) -> None:
        super().stage_through(stage)
        self.open_loop.stage_through(stage)

    @property
    def snapshot(self) -> tuple[Duty, ...] | None:
        return self.open_loop.snapshot

    @property
    def latest(self) -> tuple[Duty, ...] | None:
        return self.open_loop.latest

    @property
    def safe(self) -> bool:
        return self.open_loop.safe and not any(self._positional)

    @property
    def publications(self) -> int:
        return self.open_loop.publications

    def publish(self, duties: Sequence[int] | None, open_loop: Sequence[bool]) -> None:
        """The open-loop joints' duties (`OpenLoopDuty.publish`)."""
        self.open_loop.publish(duties, open_loop)

    def publish_position(self, modes: Sequence[int], setpoints: Sequence[float],
                         gains: Sequence[tuple[float, float, float]]) -> None:
        """Joint j in a position mode gets set-point `setpoints[j]` (rad) and gains
        (stiffness, damping, feed-forward torque); every other joint leaves the spring law.
        Raises ValueError (naming joint and field) for a value the law refuses; then nothing
        is handed over (every joint keeps its command)."""
        commands = list(self.latest_commands)
        for j, mode in enumerate(modes):
            if mode in POSITION_MODES:
                k, b, ff = gains[j]
                commands[j] = self.spring.command_for(j, mode, q_set=setpoints[j], stiffness=k, damping=b,
                                                      tau_ff=ff, coactivation=self.coactivation[j])
            elif commands[j].mode != MODE_DISABLED:
                commands[j] = self.spring.command_for(j, MODE_DISABLED)
        self._hand_over_position(tuple(commands), tuple(m in POSITION_MODES for m in modes))

    def enter_position(self, joint: int) -> None:
        """A joint switches into a position mode: its pot history starts afresh (a stale
        previous reading would look like a slipped pot), and its set-point tracking has no
        history (no set-point rate, nothing integrated)."""
        self.hand_over(self._start_afresh, joint)

    def step_background(self, raw: Sequence[int]) -> None:
        """The background work of one PWM period at these pot readings (link thread or
        lockstep loop; not the tick): the table computed now, handed to the tick."""
        if self.background is not None:
            self.hand_over(self.background.install, self.background.table_for(raw))

    def set_foot_forces(self, forces: Sequence[float]) -> None:
        """The newest FOOT_FORCES, for the next background step; ValueError (naming leg and
        component) if unusable."""
        if self.background is not None:
            self.background.set_foot_forces(forces)

    def publish_safe(self) -> None:
        if self.background is not None:
            self.background.clear_foot_forces()  # the next table has no feed-forward
        self._hand_over_position(disabled(self.latest_commands), (False,) * self.joints)
        self.open_loop.publish_safe()

    def _hand_over_position(self, commands: tuple[JointCommand, ...], positional: tuple[bool, ...]) -> None:
        self.latest_commands, self.latest_positional = commands, positional
        self.hand_over(self._install_position, commands, positional)

    # ---- installs: the tick adopts them (or they are made at once) ---------------------------
    def _install_position(self, commands: tuple[JointCommand, ...], positional: tuple[bool, ...]) -> None:
        self.spring.install(commands)
        self._positional = positional

    def _start_afresh(self, joint: int) -> None:
        self.spring.clear_faults(joint)
        if self.tracking is not None:
            self.tracking.reset(joint)

    def record_joint(self, joint: int, mode: list[int], setpoint: list[float], torque: list[float],
                     velocity: list[float], fault: list[int]) -> None:
        """What `duty` just did for `joint` (`llc.frames.LawRecord`: the scheduler calls this in
        the same tick, for `/llc/joints`). A position joint: the spring law's
        (`SpringLaw.record_joint`: mode 2 or 3, set-point, torque after the limits, velocity
        estimate, fault; torque and velocity NaN once faulted). Any other joint went through
        `OpenLoopDuty`: mode 1 (open-loop) when it had a duty, 0 when disabled (or the link is
        safe); set-point, torque and velocity NaN (that law has none), fault 0. The command is
        the one `duty` used: the node's changes are adopted at the start of a step, never
        between these two calls. Real-time: reads and stores only (NAN is one shared float,
        nothing is allocated)."""
        if self._positional[joint]:
            self.spring.record_joint(joint, mode, setpoint, torque, velocity, fault)
            return
        snap = self.open_loop.snapshot
        mode[joint] = MODE_DISABLED if snap is None or snap[joint] is None else 1  # 1: MODE_OPEN_LOOP
        setpoint[joint] = torque[joint] = velocity[joint] = NAN
        fault[joint] = 0
