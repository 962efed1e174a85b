"""`SpringLaw`: the LLC's spring-like local joint control, a `llc.laws.ControlLaw`.

Once per joint PWM period (inside the 125 us tick; real-time: no I/O, no allocation beyond
floats and the returned tuple), for joint j:

1. Pot -> angle. counts 0 .. 2^bits - 1 map linearly onto the pot's span, the joint range
   widened by `robot.adc.pot_margin_rad` at each end (`JointConfig.pot_span`; as
   `sim_backend.sensors` maps them; margin 0: lesson 7.3.2's pot travel = joint range).
2. Sensor check (latched faults, `FAULT_*`): a reading at a rail (<= `rail_counts` from 0 or
   from full scale: saturated channel, broken wiper or lead) or a change larger than
   `max_jump_rad` per period since the previous reading (a pot slipping on its shaft) disables
   the joint (None: both valves off) until `clear_faults(j)`. The previous reading is normally
   one period old; after a stall whose skipped ticks held the joint's slot (`llc.runner`'s skip
   policy) it is as many periods old as passed, and the bound grows with them: the joint really
   moved for that long, with its valves held. The check runs in every mode, so a fault
   is seen even while the joint is disabled. A stuck pot is not detected: a still joint reads
   the same, and nothing but the pot tells the law where the joint is.
3. Velocity. qdot is a first-order low-pass of the difference quotient at the joint's
   update rate T = 1/pwm_hz: qdot_k = qdot_{k-1} + alpha ((q_k - q_{k-1})/T - qdot_{k-1}),
   alpha = 1 - exp(-2 pi f_c T) (f_c = `velocity_cutoff_hz`, default 10 Hz: alpha = 0.544 at
   80 Hz); across skipped periods the quotient divides by the time that passed. A position
   step D gives qdot = alpha D/T in its period, then decays by (1 - alpha)
   per period; a ramp of slope s is followed with error s (1-alpha)^k. The first period after
   start or a fault clear has no previous reading and estimates qdot = 0.
4. Torque (modes `MODE_POSITION`, `MODE_POSITION_FF`): tau = K (q_set - q) - B qdot + tau_ff
   (tau_ff only in MODE_POSITION_FF: the commanded one plus the posture controller's
   tau = -J^T F of the joint's foot force, the `feedforward` hook, computed by the
   background work), plus in both position modes the `load_feedback` hook's torque (positive
   load feedback from the leg's strain gages, seed 7.1.4, `llc.control.strain`; exactly 0.0
   while off, NaN/inf faults the joint FAULT_NUMERIC). Positive torque increases q (the
   extensor extends the cylinder, `kinematics.linkage`). And the `tracking` hook's torque in both
   position modes: velocity feed-forward on the set-point's rate and integral action
   (`llc.control.tracking`; exactly 0.0 while off).
5. Joint limits (no command can override): within `limit_margin_rad` (default 5 deg, at most a
   quarter of the range) of a limit, torque toward that limit is scaled by distance/margin,
   reaching 0 at the limit; at or beyond the limit, torque toward it is dropped and a restoring
   torque `limit_stiffness` x overshoot is added. The limits are the config's range moved in by
   `limit_inset_rad` (default 0: with the pot spanning the range exactly, "beyond" reads as a
   rail and faults first; a pot margin or an inset gives the restoring torque room to act).
6. Torque -> cylinder force F = tau / r(q), r = `moment_arm(j, q)` (m, positive; injected so the
   LLC does not depend on the simulator). F > 0 is the extensor's job, F <= 0 the flexor's
   (`sim_backend.pneumatics`: F = p_ext A_ext - p_flex A_flex).
7. Coactivation c (% duty, per joint, default 0; the seed uses 20-30 % for damping, 7.1.1): the
   passive side runs at c, and so pushes back with F_c = curve(c) x P A_passive. The active side
   must deliver |F| on top of that, so its duty is curve^-1((|F| + F_c) / (P A_active)): the net
   force is F by the valve curves, with no jump in force where F changes sign (only the
   coactivation level switches sides). If that saturates the active valve (100 %), the passive
   side is lowered so that net force keeps the sign of F (with unequal piston areas, both sides
   at 100 % would push the extensor's way whatever F asks).
8. Normalisation: P = `supply_pa`, A_ext = n pi bore^2 / 4, A_flex = n pi (bore^2 - rod^2) / 4;
   duty through that valve's curve (`ValveCurves`: Eq. (21) unless a table replaces it).

`MODE_OPEN_LOOP` returns the commanded duties unchanged (the limit ramp needs a torque and
does not apply; faults still disable). `MODE_DISABLED` returns None.

Commands: a link thread calls `publish(...)`, which validates every field and stores one
`JointCommand` tuple into a preallocated list (one store, atomic under the GIL: the tick sees
the old command or the new one, never a mix). The tick never validates, so nothing it reads
can be NaN or out of range; the output is checked anyway (a NaN from a curve or the moment
arm faults the joint, `FAULT_NUMERIC`), so no input yields a duty outside 0..100 or NaN.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

from llc.control.valve_curve import ValveCurve, ValveCurves
from llc.laws import Duty

if TYPE_CHECKING:
    from config.schema import JointConfig, Robot3Config

MomentArm = Callable[[int, float], float]

MODE_DISABLED, MODE_OPEN_LOOP, MODE_POSITION, MODE_POSITION_FF = 0, 1, 2, 3
MODES = ("disabled", "open_loop", "position", "position_ff")

FAULT_NONE = 0
FAULT_RAIL_LOW = 1  # pot at 0 counts: broken wiper/lead or saturated low
FAULT_RAIL_HIGH = 2  # pot at full scale: saturated high
FAULT_JUMP = 3  # reading moved more than max_jump_rad in one period: slipped pot
FAULT_NUMERIC = 4  # moment arm not positive and finite, or a curve returned NaN
FAULTS = ("none", "rail_low", "rail_high", "jump", "numeric")


class JointCommand(NamedTuple):
    mode: int = MODE_DISABLED
    q_set: float = 0.0  # rad
    stiffness: float = 0.0  # K, N m / rad
    damping: float = 0.0  # B, N m s / rad
    tau_ff: float = 0.0  # N m (MODE_POSITION_FF only)
    coactivation: float = 0.0  # % duty on the passive side
    extensor_duty: float = 0.0  # % (MODE_OPEN_LOOP only)
    flexor_duty: float = 0.0


def disabled(commands: Sequence[JointCommand]) -> tuple[JointCommand, ...]:
    """The same commands, every joint's mode disabled (the safe state keeps the set-points)."""
    return tuple(c if c.mode == MODE_DISABLED else c._replace(mode=MODE_DISABLED) for c in commands)


class _Joint(NamedTuple):
    """Per-joint constants, fixed at construction."""

    channel: int
    min_rad: float
    rad_per_count: float
    full: int  # full-scale count
    ext_valve: int
    flex_valve: int
    fmax_ext: float  # N: supply pressure x extensor area
    fmax_flex: float
    lo: float  # law limits (rad)
    hi: float
    margin: float
    max_jump_counts: float


class SpringLaw:
    def __init__(
        self,
        joints: Sequence[JointConfig],
        adc_bits: int,
        pwm_hz: int,
        supply_pa: float,
        moment_arm: MomentArm,
        curves: ValveCurves | None = None,
        *,
        pot_margin_rad: float,  # `robot.adc.pot_margin_rad` (no default: see angle_of_counts)
        velocity_cutoff_hz: float = 10.0,
        limit_margin_rad: float = math.radians(5.0),
        limit_inset_rad: float = 0.0,
        limit_stiffness: float = 20.0,  # N m / rad beyond a limit: this project's choice
        max_jump_rad: float = 0.25,  # per period: 20 rad/s at 80 Hz, beyond any real joint
        rail_counts: int = 0,
        max_stiffness: float = 1000.0,  # publish refuses K, B, |tau_ff| above these
        max_damping: float = 100.0,
        max_torque: float = 200.0,
    ) -> None:
        _positive("supply_pa", supply_pa)
        _positive("pwm_hz", pwm_hz)
        _positive("velocity_cutoff_hz", velocity_cutoff_hz)
        _positive("max_jump_rad", max_jump_rad)
        if not (math.isfinite(limit_margin_rad) and limit_margin_rad >= 0.0):
            raise ValueError(f"limit_margin_rad must be >= 0, got {limit_margin_rad}")
        if not (math.isfinite(limit_stiffness) and limit_stiffness >= 0.0):
            raise ValueError(f"limit_stiffness must be >= 0, got {limit_stiffness}")
        self.curves = curves if curves is not None else ValveCurves()
        self.moment_arm = moment_arm
        # the position error's filter, once per period per joint (`llc.control.filters.
        # LeadCompensator.step`); None: the error as it is
        self.error_filter: Callable[[int, float], float] | None = None
        # the posture controller's feed-forward torque of a joint (tau = -J^T F from the
        # background work, `llc.control.background.BackgroundKinematics.tau_ff`), added in
        # MODE_POSITION_FF on top of the commanded tau_ff; None: only the commanded one
        self.feedforward: Callable[[int], float] | None = None
        # positive load feedback torque of a joint from the raw counts (its leg's strain gages,
        # `llc.control.strain.LegLoadFeedback`), added in both position modes; None: none
        self.load_feedback: Callable[[int, Sequence[int]], float] | None = None
        # set-point tracking torque of a joint from (joint, q_set, q): velocity feed-forward and
        # integral action (`llc.control.tracking.SetpointTracking.torque`), added in both
        # position modes; None: none (and exactly 0.0 while a joint's gains are off)
        self.tracking: Callable[[int, float, float], float] | None = None
        self.names = tuple(j.name for j in joints)
        self._labels = tuple(f"joint {i} ({n})" for i, n in enumerate(self.names))  # for errors
        self.max_stiffness, self.max_damping, self.max_torque = max_stiffness, max_damping, max_torque
        self.pwm_hz = float(pwm_hz)
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * velocity_cutoff_hz / pwm_hz)
        self.limit_stiffness = float(limit_stiffness)
        self.rail_counts = int(rail_counts)
        full = (1 << adc_bits) - 1
        consts = []
        for j in joints:
            valves = self.curves.valves
            if not (0 <= j.extensor_valve < valves and 0 <= j.flexor_valve < valves):
                raise ValueError(f"joint {j.name}: valves outside the {valves} valve curves")
            lo, hi = j.min_rad + limit_inset_rad, j.max_rad - limit_inset_rad
            if not lo < hi:
                raise ValueError(f"joint {j.name}: limit_inset_rad {limit_inset_rad} leaves no range")
            pot_lo, pot_hi = j.pot_span(pot_margin_rad)
            scale = (pot_hi - pot_lo) / full
            consts.append(_Joint(
                j.pot_channel, pot_lo, scale, full, j.extensor_valve, j.flexor_valve,
                supply_pa * j.cylinder.extensor_area_m2, supply_pa * j.cylinder.flexor_area_m2,
                lo, hi, min(limit_margin_rad, (hi - lo) / 4.0), max_jump_rad / scale,
            ))
        self._joints = tuple(consts)
        # the joint's own range, widened by a rounding's worth (min + 1.0 (max - min) > max)
        self._setpoint_range = tuple((j.min_rad - 1e-9, j.max_rad + 1e-9) for j in joints)
        n = len(consts)
        # Preallocated per-joint state. The link thread only replaces `_commands[j]` and calls
        # clear_faults; everything else belongs to the tick thread.
        self._commands: list[JointCommand] = [
            JointCommand(q_set=(j.min_rad + j.max_rad) / 2.0) for j in joints]
        self.faults: list[int] = [FAULT_NONE] * n
        self.fault_counts: list[int] = [0] * n  # how often each joint has faulted (for status)
        self._prev: list[float] = [-1.0] * n  # previous pot count; < 0: none yet
        self._prev_period: list[int] = [0] * n  # the period of that reading
        self.q: list[float] = [0.0] * n  # last estimates, for logging and tests
        self.qdot: list[float] = [0.0] * n
        self.torque: list[float] = [0.0] * n  # after the limit ramp
        self.force: list[float] = [0.0] * n

    @classmethod
    def from_config(cls, cfg: Robot3Config, moment_arm: MomentArm, supply_pa: float,
                    curves: ValveCurves | None = None, **options: Any) -> SpringLaw:
        options.setdefault("pot_margin_rad", cfg.robot.adc.pot_margin_rad)
        return cls(cfg.robot.joints, cfg.robot.adc.bits, cfg.llc.pwm_hz, supply_pa, moment_arm,
                   curves if curves is not None else ValveCurves(cfg.robot.valves),
                   **options)

    # ---- link thread ---------------------------------------------------------------------
    def publish(self, joint: int, mode: int, q_set: float | None = None, stiffness: float = 0.0,
                damping: float = 0.0, tau_ff: float = 0.0, coactivation: float = 0.0,
                extensor_duty: float = 0.0, flexor_duty: float = 0.0) -> JointCommand:
        """Validate and install joint `joint`'s command (`command_for`, `install`); takes
        effect at its next period. Not real-time."""
        cmd = self.command_for(joint, mode, q_set, stiffness, damping, tau_ff, coactivation,
                               extensor_duty, flexor_duty)
        self._commands[joint] = cmd  # one store
        return cmd

    def command_for(self, joint: int, mode: int, q_set: float | None = None, stiffness: float = 0.0,
                    damping: float = 0.0, tau_ff: float = 0.0, coactivation: float = 0.0,
                    extensor_duty: float = 0.0, flexor_duty: float = 0.0) -> JointCommand:
        """Joint `joint`'s command, validated: a ValueError names the joint and the field for
        anything non-finite or out of range (nothing is clamped silently). Pure."""
        if not 0 <= joint < len(self._joints):
            raise ValueError(f"joint {joint} does not exist (0..{len(self._joints) - 1})")
        name = self._labels[joint]
        if mode not in (MODE_DISABLED, MODE_OPEN_LOOP, MODE_POSITION, MODE_POSITION_FF):
            raise ValueError(f"{name}: mode {mode!r} is not one of 0..3 {MODES}")
        lo, hi = self._setpoint_range[joint]
        if q_set is None:
            q_set = (lo + hi) / 2.0
        # the usual command, every field a float in range: what `_field` passes as it is, with
        # its checks made here in one expression (the link thread makes 24 of these a period)
        if (type(q_set) is float and lo <= q_set <= hi
                and type(stiffness) is float and 0.0 <= stiffness <= self.max_stiffness
                and type(damping) is float and 0.0 <= damping <= self.max_damping
                and type(tau_ff) is float and -self.max_torque <= tau_ff <= self.max_torque
                and type(coactivation) is float and 0.0 <= coactivation <= 100.0
                and type(extensor_duty) is float and 0.0 <= extensor_duty <= 100.0
                and type(flexor_duty) is float and 0.0 <= flexor_duty <= 100.0):
            return JointCommand(mode, q_set, stiffness, damping, tau_ff, coactivation, extensor_duty,
                                flexor_duty)
        cmd = JointCommand(
            mode,
            _field(name, "q_set", q_set, lo, hi),
            _field(name, "stiffness", stiffness, 0.0, self.max_stiffness),
            _field(name, "damping", damping, 0.0, self.max_damping),
            _field(name, "tau_ff", tau_ff, -self.max_torque, self.max_torque),
            _field(name, "coactivation", coactivation, 0.0, 100.0),
            _field(name, "extensor_duty", extensor_duty, 0.0, 100.0),
            _field(name, "flexor_duty", flexor_duty, 0.0, 100.0),
        )
        return cmd

    def command(self, joint: int) -> JointCommand:
        return self._commands[joint]

    @property
    def commands(self) -> tuple[JointCommand, ...]:
        return tuple(self._commands)

    def install(self, commands: Sequence[JointCommand]) -> None:
        """Every joint's command at once (prepared by `command_for`): one store each, no
        allocation. Real-time (the tick adopts a commit with it, `llc.commits`)."""
        self._commands[:] = commands

    def disable_all(self) -> None:
        self.install(disabled(self.commands))

    def clear_faults(self, joint: int) -> None:
        """Unlatch joint `joint`'s fault; its next period starts afresh (no jump check, qdot 0)."""
        self._prev[joint] = -1.0
        self.faults[joint] = FAULT_NONE

    # ---- tick thread ---------------------------------------------------------------------
    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        """(extensor %, flexor %) for this period, or None (disabled or faulted). Real-time."""
        if self.faults[joint]:
            return None
        # one unpack of the joint's constants: cheaper than NamedTuple attribute lookups
        ch, min_rad, scale, full, ev, fv, fmax_ext, fmax_flex, lo, hi, m, max_jump = self._joints[joint]
        counts = raw[ch]
        rail = self.rail_counts
        if counts <= rail:
            return self._fault(joint, FAULT_RAIL_LOW)
        if counts >= full - rail:
            return self._fault(joint, FAULT_RAIL_HIGH)
        prev = self._prev[joint]
        q = min_rad + counts * scale
        if prev < 0.0:
            qdot = 0.0
        else:
            step = counts - prev
            elapsed = period - self._prev_period[joint]
            if elapsed > 1:  # the slot was skipped in a stall: the reading is that many periods old
                step /= elapsed
            if step > max_jump or -step > max_jump:
                return self._fault(joint, FAULT_JUMP)
            qdot = self.qdot[joint]
            qdot += self.alpha * (step * scale * self.pwm_hz - qdot)
        self._prev[joint] = counts
        self._prev_period[joint] = period
        self.q[joint] = q
        self.qdot[joint] = qdot

        mode, q_set, k, b, tau_ff, coact, d_ext, d_flex = self._commands[joint]
        if mode == MODE_DISABLED:
            return None
        if mode == MODE_OPEN_LOOP:
            return d_ext, d_flex
        error = q_set - q
        lead = self.error_filter
        if lead is not None:  # the lead compensator (off per joint unless enabled: then error as is)
            error = lead(joint, error)
        tau = k * error - b * qdot
        if mode == MODE_POSITION_FF:
            tau += tau_ff
            posture = self.feedforward
            if posture is not None:
                ff = posture(joint)
                if ff != ff:  # NaN cannot come from validated forces; never let it reach a valve
                    return self._fault(joint, FAULT_NUMERIC)
                tau += ff
        load = self.load_feedback
        if load is not None:  # positive load feedback (seed 7.1.4): exactly 0.0 while off
            lf = load(joint, raw)
            if lf != 0.0:  # off adds nothing, not even +0.0 (tau stays bit for bit)
                if lf - lf != 0.0:  # NaN or inf: never let it reach a valve
                    return self._fault(joint, FAULT_NUMERIC)
                tau += lf
        track = self.tracking
        if track is not None:
            tt = track(joint, q_set, q)
            if tt != 0.0:  # off adds nothing (tau stays bit for bit)
                if tt - tt != 0.0:
                    return self._fault(joint, FAULT_NUMERIC)
                tau += tt

        # joint limits: ramp torque toward a near limit to zero; restore beyond it
        if q >= hi - m:
            if q >= hi:
                tau = (tau if tau < 0.0 else 0.0) - self.limit_stiffness * (q - hi)
            elif tau > 0.0:
                tau *= (hi - q) / m
        elif q <= lo + m:
            if q <= lo:
                tau = (tau if tau > 0.0 else 0.0) + self.limit_stiffness * (lo - q)
            elif tau < 0.0:
                tau *= (q - lo) / m
        self.torque[joint] = tau

        r = self.moment_arm(joint, q)
        if not 1e-6 < r < 10.0:  # also false for NaN
            return self._fault(joint, FAULT_NUMERIC)
        force = tau / r
        self.force[joint] = force
        curves = self.curves.curves
        if force > 0.0:
            active = self._side(curves[ev], curves[fv], force, fmax_ext, fmax_flex, coact)
        else:
            active = self._side(curves[fv], curves[ev], -force, fmax_flex, fmax_ext, coact)
        act, passive = active
        if not (0.0 <= act <= 100.0 and 0.0 <= passive <= 100.0):  # a custom curve misbehaved
            return self._fault(joint, FAULT_NUMERIC)
        return (act, passive) if force > 0.0 else (passive, act)

    @staticmethod
    def _side(active: ValveCurve, passive: ValveCurve, need: float, fmax_act: float, fmax_pas: float,
              coact: float) -> tuple[float, float]:
        """(active duty, passive duty) for a net force `need` >= 0 N on the active side."""
        if coact <= 0.0:
            return active.duty(need / fmax_act), 0.0
        pas_force = passive.force(coact) * fmax_pas
        total = need + pas_force
        d_act = active.duty(total / fmax_act)
        if pas_force <= 0.0:
            return d_act, coact
        cap = active.force(100.0) * fmax_act
        if total <= cap:
            return d_act, coact
        # active side saturated: lower the passive side so the net force keeps its sign
        room = cap - need
        if room <= 0.0:
            return d_act, 0.0
        d_pas = passive.duty(room / fmax_pas)
        if passive.force(d_pas) * fmax_pas > room:
            d_pas = 0.0  # the curve's floor (e.g. Eq. (21)'s onset) is still too much
        return d_act, d_pas if d_pas < coact else coact

    def _fault(self, joint: int, code: int) -> Duty:
        """Latch `code` on `joint`; the joint is disabled (None) until clear_faults."""
        self.faults[joint] = code
        self.fault_counts[joint] += 1
        return None

    # ---- read-only: what the tick just did, for the log -----------------------------------
    def record_joint(self, joint: int, mode: list[int], setpoint: list[float], torque: list[float],
                     velocity: list[float], fault: list[int]) -> None:
        """Element `joint` of each list: what `duty` did for `joint` in the period it just ran
        (`llc.frames.LawRecord`, called by the scheduler in the same tick). Mode: the command's;
        set-point (rad): the command's in the position modes, else NaN; torque (N m, after the
        limit ramp): in the position modes, else NaN; velocity (rad/s): the estimate in every
        mode; fault: the latched `FAULT_*` (a faulted joint's torque and velocity are NaN: none
        was computed in this period). Real-time: reads and stores only, no allocation."""
        cmd = self._commands[joint]
        m = cmd[0]
        f = self.faults[joint]
        mode[joint] = m
        fault[joint] = f
        position = m >= MODE_POSITION  # MODE_POSITION or MODE_POSITION_FF (publish allows 0..3)
        nan = math.nan  # one float object: nothing allocated
        setpoint[joint] = cmd[1] if position else nan
        torque[joint] = self.torque[joint] if position and not f else nan
        velocity[joint] = nan if f else self.qdot[joint]


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be positive and finite, got {value}")


def _field(name: str, field: str, value: object, lo: float, hi: float) -> float:
    if type(value) is float and lo <= value <= hi:  # the usual case (NaN fails the comparison)
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name}: {field} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: {field} must be finite, got {v}")
    if not lo <= v <= hi:
        raise ValueError(f"{name}: {field} {v:g} is outside {lo:g}..{hi:g}")
    return v


# ---- micro-benchmark: python -m llc.control.joint_law ------------------------------------
def _stand_in_arm(cfg: Robot3Config) -> MomentArm:
    """A stand-in moment arm of the right size and shape (peak mid-range, 20 mm x stroke/2"):
    the LLC's own come precomputed from its background work (`llc.control.background`)."""
    mids = tuple((j.min_rad + j.max_rad) / 2.0 for j in cfg.robot.joints)
    peaks = tuple(0.4 * j.cylinder.stroke_m for j in cfg.robot.joints)
    cos = math.cos

    def arm(joint: int, q: float) -> float:
        return peaks[joint] * (0.6 + 0.4 * cos(q - mids[joint]))
    return arm


def benchmark(repeats: int = 2000) -> dict[str, float]:
    from config import load_config

    cfg = load_config()
    law = SpringLaw.from_config(cfg, _stand_in_arm(cfg), cfg.sim.pneumatics.supply_pa)
    joints = cfg.robot.joints
    raw = [2048] * cfg.robot.adc.channels
    for j, jc in enumerate(joints):
        law.publish(j, MODE_POSITION_FF, q_set=(jc.min_rad * 0.4 + jc.max_rad * 0.6), stiffness=20.0,
                    damping=0.5, tau_ff=0.3, coactivation=25.0)
    ns = time.perf_counter_ns
    one: list[float] = []
    frame: list[float] = []
    n = len(joints)
    duty = law.duty
    for period in range(repeats):
        wobble = (period % 7) - 3  # a moving reading: the velocity filter and both sides work
        for j, jc in enumerate(joints):
            raw[jc.pot_channel] = 2048 + 40 * wobble + j
        t0 = ns()
        duty(0, 0, period, raw)
        t1 = ns()
        for j in range(n):
            duty(j, 0, period, raw)
        t2 = ns()
        one.append((t1 - t0) / 1e3)
        frame.append((t2 - t1) / 1e3)
    assert not any(law.faults), law.faults
    return {"per_call_us_median": statistics.median(one),
            "per_call_us_p99": sorted(one)[int(0.99 * len(one))],
            "all_joints_us_median": statistics.median(frame), "joints": float(n)}


def main() -> None:
    from config import load_config
    from config.slots import build_slot_plan

    result = benchmark()
    worst = max(len(js) for js in build_slot_plan(load_config()).joints_starting_at())
    print(f"SpringLaw.duty: median {result['per_call_us_median']:.2f} us per call "
          f"(p99 {result['per_call_us_p99']:.2f} us); all {int(result['joints'])} joints in one "
          f"period: median {result['all_joints_us_median']:.1f} us")
    print(f"worst slot starts {worst} joint(s): the law adds about "
          f"{worst * result['per_call_us_median']:.2f} us (median) to the worst tick; budget 40 us")


if __name__ == "__main__":
    main()
