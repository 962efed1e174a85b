"""The LLC's time-division tick scheduler: the functional core of the 8 kHz interrupt.

No I/O happens here. The shell (`llc.runner`) does, in every tick k:

    sched.take_hand_offs(k)                 # the node's commit, an e-stop
    hal.write_outputs(k, sched.output)      # the mask computed in tick k-1
    hal.read_channels(k, sched.channels(k), sched.raw)
    sched.step_taken(k)                     # laws, pulse engine -> sched.output for k+1

`step` records the frame (the written mask and the samples), runs the control law of every
joint whose PWM period begins at k, and lets the pulse engine compute the next mask. Given
the same config, law and samples it produces the same masks, tick for tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from config.schema import Robot3Config
from config.slots import SlotPlan, build_slot_plan
from llc.commits import Commits
from llc.errors import SchedulerError
from llc.frames import DISABLED, NAN, FrameQueue, FrameRecord, LawRecord
from llc.laws import ControlLaw
from llc.pulse import PulseEngine, PulseFrequency, SawtoothPWM, WindowPWM


@dataclass
class SchedulerCounters:
    ticks: int = 0
    frames: int = 0
    law_runs: int = 0
    bad_duty: int = 0  # NaN or non-number from a law: driven as 0
    clamped_duty: int = 0  # outside 0..100: clamped
    law_errors: int = 0  # the law raised: that joint disabled for the period
    skipped: int = 0  # ticks that did not run (the tick loop's skip policy): no sample, no law


def make_engine(scheme: str, plan: SlotPlan, valve_of_joint: Sequence[tuple[int, int]],
                valves: int, open_delay_ticks: int, pfm_pulse_ticks: int) -> PulseEngine:
    n = plan.ticks_per_period
    if scheme == "simple":
        return WindowPWM(n, valves, lead=0)
    if scheme == "predicted":
        return WindowPWM(n, valves, lead=open_delay_ticks)
    if scheme == "continuous":
        phase = [0] * valves
        for joint, (ext, flex) in enumerate(valve_of_joint):
            phase[ext] = phase[flex] = plan.joint_phase[joint]
        return SawtoothPWM(n, valves, phase)
    if scheme == "pfm":
        return PulseFrequency(n, valves, pfm_pulse_ticks)
    raise SchedulerError(f"unknown pulse scheme {scheme!r}")


class TickScheduler:
    """The functional core of the tick (module docstring), one instance per LLC.

    Duty dithering (`llc.duty_dither`, off by default): the valves run at whole-percent duty
    (one tick of a 100-tick period), so a law asking 30.4 % gets 30 % for ever, and on a steep
    valve one percent of duty is more than 5 % of the force. With dithering on, each
    valve's fractional duty is diffused over its PWM periods (first-order sigma-delta): the
    law's float duty plus that valve's carried residual is rounded to whole percent (halves
    up), and the residual (wanted minus driven, in [-0.5, 0.5)) carries into the valve's next
    period. Every period still drives a whole percent within 1 of the command (the hardware's
    resolution); over N periods the driven duties average to the command within 1/N percent.
    This works because the chamber volume low-passes the 80 Hz PWM far below 40 Hz (the
    fastest dither alternation): the pressure, and so the force, follows the average of
    30, 31, 30, 30, 31, ... %, not each period. The residual is 0 again whenever the joint is
    disabled (None, or the law raised), and whenever a duty is commanded as exactly 0 or
    100 %, NaN/garbage or out of range (clamped): a residual never makes a disabled, shut or
    faulted valve fire. The frame's duty record is the whole percent actually driven. Off, the
    masks are bit-identical to the plain quantiser's; with integer duties they are the same
    either way. Not with `continuous` PWM, whose law runs every tick (refused by the config).
    """

    def __init__(
        self,
        plan: SlotPlan,
        valve_of_joint: Sequence[tuple[int, int]],
        channels: int,
        engine: PulseEngine,
        law: ControlLaw,
        tick_hz: int,
        frame_queue: int = 64,
        duty_dither: bool = False,
    ) -> None:
        self.plan = plan
        self.n = plan.ticks_per_period
        self.tick_hz = tick_hz
        self.engine = engine
        self.law = law
        self.valve_of_joint = tuple(valve_of_joint)
        self.raw = [0] * channels  # latest raw count of every channel; the HAL writes here
        self.counters = SchedulerCounters()
        self.output = 0  # the mask to write at the start of the next tick
        self._enabled_mask = (1 << engine.valves) - 1
        self._every_tick = engine.every_tick
        # the engine's begin-of-tick hook, if it has one (only `pfm` does): a call a tick saved
        has_begin = type(engine).begin_tick is not PulseEngine.begin_tick
        self._begin_tick = engine.begin_tick if has_begin else None
        all_channels = tuple(range(channels))
        if self._every_tick:
            self._slot_channels = tuple(all_channels for _ in range(self.n))
        else:
            self._slot_channels = plan.slot_channels
        self._starting = plan.joints_starting_at()
        self._first = plan.joint_first_period
        self._all_joints = tuple(range(len(self.valve_of_joint)))
        # what a run tick does at each slot, looked up once: (channels to record, joints whose
        # law may run: every joint every tick with `continuous`, else those starting there,
        # each with its first tick)
        laws_at = tuple(self._all_joints for _ in range(self.n)) if self._every_tick else self._starting
        self._work = tuple((self._slot_channels[slot], tuple((j, self._first[j]) for j in laws_at[slot]))
                           for slot in range(self.n))
        capacity = sum(len(chs) for chs in self._slot_channels)
        self.frames = FrameQueue(frame_queue, self.n, capacity, engine.valves, len(self.valve_of_joint))
        # the law's optional per-joint record hook (`llc.frames.LawRecord`), looked up once: a
        # law without one (ConstantDuty, OpenLoopDuty, the replay's RecordedDuty) gets mode 0
        # or 1 from its duty and NaN/0 for the rest
        self._law_record: LawRecord | None = getattr(law, "record_joint", None)
        self.record_errors = 0  # the hook raised (the duty stands; that joint's fields are reset)
        self._all_disabled = [DISABLED] * engine.valves
        self._frame = self.frames.filling
        self._frame.tick_hz = tick_hz
        if duty_dither and engine.every_tick:
            raise SchedulerError("duty dithering is per PWM period: not with a law run every tick")
        self._dither = duty_dither
        # each valve's carried duty residual (percent, in [-0.5, 0.5)), preallocated: the tick
        # only overwrites floats in place
        self._residual = [0.0] * engine.valves
        # the node's hand-offs, adopted whole at the start of a step (`llc.commits`)
        self.commits = Commits()

    @classmethod
    def from_config(cls, cfg: Robot3Config, law: ControlLaw) -> TickScheduler:
        plan = build_slot_plan(cfg)
        valve_of_joint = [(j.extensor_valve, j.flexor_valve) for j in cfg.robot.joints]
        engine = make_engine(cfg.llc.pulse_scheme, plan, valve_of_joint, cfg.robot.valves,
                             cfg.llc.open_delay_ticks, cfg.llc.pfm_pulse_ticks)
        return cls(plan, valve_of_joint, cfg.robot.adc.channels, engine, law,
                   cfg.llc.tick_hz, cfg.llc.frame_queue, cfg.llc.duty_dither)

    @property
    def samples_every_tick(self) -> bool:
        return self._every_tick

    @property
    def max_channels_per_slot(self) -> int:
        return max(len(chs) for chs in self._slot_channels)

    def channels(self, tick: int) -> tuple[int, ...]:
        """The channels to sample in `tick`. Real-time."""
        return self._slot_channels[tick % self.n]

    @property
    def slot_channels(self) -> tuple[tuple[int, ...], ...]:
        """`channels` of every slot 0..N-1 (the tick loop indexes it: a call a tick saved)."""
        return self._slot_channels

    def take_hand_offs(self, tick: int) -> None:
        """What other threads handed this tick: the node's commits (`llc.commits`), then a
        changed e-stop request. The tick loop calls it before it writes the tick's mask (so a
        stop adopted at tick k writes 0 at k) and then steps with `step_taken`; `step` calls
        it first thing, so a caller driving `step` alone needs nothing else. Real-time."""
        commits = self.commits
        if commits.committed != commits.adopted:  # the node handed something over: all of it now
            commits.adopt(tick)
        if self._estop_request is not self._estopped:  # estop()/release() asked (see estop)
            self._apply_estop(tick)

    def step(self, tick: int) -> int:
        """Everything tick `tick` computes, its hand-offs first; returns the mask for tick+1.
        Real-time."""
        self.take_hand_offs(tick)
        return self._advance(tick, self.output, True)

    def step_taken(self, tick: int) -> int:
        """`step` for the tick loop, which took the tick's hand-offs before it wrote the tick's
        mask: taking again here would adopt a stop the link thread asked for between the write
        and now at this tick, whose mask went out unstopped (`estop_tick` must be the first
        tick written 0). Real-time."""
        return self._advance(tick, self.output, True)

    def skip(self, tick: int, held: int) -> int:
        """Tick `tick` did not run (`llc.runner`'s skip policy: its slot passed in a stall):
        the outputs held `held` through it, nothing was sampled, and no law runs (a joint
        whose period began in it keeps what its last law gave the pulse engine, a period
        more of the same duty). The engine steps through the tick, so its edges stay on
        absolute time; the frame records the held mask and no sample. Returns the mask for
        tick+1. Real-time."""
        self.counters.skipped += 1
        self.take_hand_offs(tick)  # a stop or a commit counts from here
        return self._advance(tick, held, False)

    def _advance(self, tick: int, written: int, ran: bool) -> int:
        """One tick, run (`ran`: its samples recorded, its laws run) or skipped; `written`:
        the mask the outputs had through it; the tick's hand-offs are taken. Real-time.

        The engine's begin-of-tick hook runs after the samples are recorded and before any
        law (neither touches what the other does)."""
        n = self.n
        slot = tick % n
        frame = self._frame
        if slot == 0:
            frame.first_tick = tick
            frame.samples = 0
            frame.duty[:] = self._all_disabled
        frame.valve_mask[slot] = written
        begin = self._begin_tick
        if ran:
            chans, joints = self._work[slot]
            if chans:
                raw = self.raw
                i = frame.samples
                channel, counts, at = frame.adc_channel, frame.adc_raw, frame.adc_tick
                for ch in chans:
                    channel[i] = ch
                    counts[i] = raw[ch]
                    at[i] = slot
                    i += 1
                frame.samples = i
            if begin is not None:
                begin(tick)
            for joint, first in joints:
                if tick >= first:
                    self._run_law(joint, tick, (tick - first) // n)
        elif begin is not None:
            begin(tick)
        self.output = output = self.engine.end_tick(tick) & self._enabled_mask

        counters = self.counters
        counters.ticks += 1
        if slot == n - 1:
            counters.frames += 1
            self._frame = frame = self.frames.push()
            frame.tick_hz = self.tick_hz
        return output

    # The e-stop hand-off. estop() and release() may be called from another thread (the LLC's
    # link thread) while the tick thread is inside step(), so they only write a request, and
    # the tick thread alone applies it, at the start of its next tick (`take_hand_offs`): the
    # engine, `_enabled_mask` and the output are never written by two threads at once (the old
    # estop() cleared the engine under a running step, and a step that had already loaded the
    # full enabled mask could store a non-zero output after it). Class defaults, so __init__
    # needs nothing: the instance attributes appear on the first request.
    _estop_request = False  # written only by estop()/release() (any thread): the stop is wanted
    _estopped = False  # written only by the tick thread (_apply_estop): the stop is in force
    estop_tick: int | None = None  # the tick at whose start the stop took effect (the acknowledgment)

    def estop(self) -> None:
        """All valves de-energized, every pending pulse forgotten, and nothing energized again
        until `release()`. Safe from any thread, at any time; never waits.

        Why it is safe under the GIL: the request is one attribute store (atomic), and it is
        never written by the tick thread, so no interleaving can lose it. `output = 0` makes a
        tick that has not started yet write 0 at once (the usual case: the tick thread sleeps
        most of its 125 µs). A step that is already running may still store a non-zero output
        after that; the tick loop takes the request before the next tick's write, clears the
        engine and masks every output with 0. So if estop() returns while step(k) runs (or
        before it starts), every mask written from tick k + 1 on is 0 (from k if no step was
        running), and every mask written from `estop_tick` on is 0. The LLC node does not call
        this directly: it stages the call with the rest of its hand-off (`llc.commits`), so the
        stop counts from the tick that adopts it, which a replay repeats."""
        self._estop_request = True
        self.output = 0

    def _apply_estop(self, tick: int) -> None:
        """The tick thread takes a changed request (`take_hand_offs`). Real-time."""
        if self._estop_request:
            self._estopped = True
            self._enabled_mask = 0
            self.engine.clear()
            self.output = 0
            self.estop_tick = tick
        else:
            self._estopped = False
            self._enabled_mask = (1 << self.engine.valves) - 1
            self.estop_tick = None

    @property
    def estop_requested(self) -> bool:
        """The stop is requested (in force from the next step on, or already: `estop_tick`)."""
        return self._estop_request

    def release(self) -> None:
        """Re-arm: valves may be energized again from the next step on, as the law commands.
        Safe from any thread (one store, as `estop`). A release before the tick thread has
        taken a stop (no step between the two calls) cancels it: only the zeroed write stays."""
        self._estop_request = False

    def _run_law(self, joint: int, tick: int, period: int) -> None:
        counters = self.counters
        counters.law_runs += 1
        ext, flex = self.valve_of_joint[joint]
        engine = self.engine
        frame = self._frame
        try:
            duty = self.law.duty(joint, tick, period, self.raw)
        except Exception:
            # a faulty law never drives a valve: the joint is off for this period
            counters.law_errors += 1
            duty = None
            _record_unknown(frame, joint)
        else:
            # what the law did, in the same tick: its hook, else 0 (disabled) or 1 (open-loop)
            hook = self._law_record
            if hook is None:
                frame.mode[joint] = 0 if duty is None else 1
            else:
                try:
                    hook(joint, frame.mode, frame.setpoint, frame.torque, frame.velocity, frame.fault)
                except Exception:
                    self.record_errors += 1
                    _record_unknown(frame, joint)
        record = frame.duty  # what the log shows was commanded (/llc/joints)
        if duty is None:
            engine.disable(tick, ext)
            engine.disable(tick, flex)
            record[ext] = record[flex] = DISABLED
            if self._dither:  # a disabled joint starts again without history
                self._residual[ext] = self._residual[flex] = 0.0
            return
        d_ext, d_flex = duty[0], duty[1]
        if self._dither:
            record[ext] = q_ext = self._quantise(d_ext, ext)
            record[flex] = q_flex = self._quantise(d_flex, flex)
        else:
            # `_quantise` inline for a float in 0..100 (halves up; exactly 0 and 100 give 0 and
            # 100 either way): a law's usual duty costs no call; anything else goes through it
            if type(d_ext) is float and 0.0 <= d_ext <= 100.0:
                q_ext = int(d_ext + 0.5)
            else:
                q_ext = self._quantise(d_ext)
            if type(d_flex) is float and 0.0 <= d_flex <= 100.0:
                q_flex = int(d_flex + 0.5)
            else:
                q_flex = self._quantise(d_flex)
            record[ext] = q_ext
            record[flex] = q_flex
        engine.set_duty(tick, ext, q_ext)
        engine.set_duty(tick, flex, q_flex)

    def _quantise(self, value: float, valve: int = -1) -> int:
        """Whole percent, halves up; NaN/inf/garbage -> 0 (counted), out of range clamped.

        With `valve` >= 0 (dithering), `value` plus the valve's residual is rounded and the
        residual becomes wanted - driven; exactly 0 or 100, garbage, NaN and clamped values
        drive as without dithering and zero the residual (class docstring). Real-time.
        """
        try:
            if 0.0 < value < 100.0:
                if valve < 0:
                    return int(value + 0.5)
                residual = self._residual
                wanted = value + residual[valve]  # in (-0.5, 100.5): driven is 0..100
                driven = int(wanted + 0.5)
                left = wanted - driven
                # [-0.5, 0.5) exactly, but for a float rounding of wanted + 0.5 up to the next
                # whole number
                residual[valve] = left if left >= -0.5 else -0.5
                return driven
            if value == 0.0 or value == 100.0:
                if valve >= 0:
                    self._residual[valve] = 0.0
                return int(value)
        except TypeError:
            if valve >= 0:
                self._residual[valve] = 0.0
            self.counters.bad_duty += 1
            return 0
        if valve >= 0:
            self._residual[valve] = 0.0
        if value != value or math.isinf(value):
            self.counters.bad_duty += 1
            return 0
        self.counters.clamped_duty += 1
        return 0 if value < 0.0 else 100


def _record_unknown(frame: FrameRecord, joint: int) -> None:
    """The /llc/joints record of a period nothing is known of (the law or its hook raised):
    mode disabled, no fault code, no set-point, torque or velocity. Real-time."""
    frame.mode[joint] = frame.fault[joint] = 0
    frame.setpoint[joint] = frame.torque[joint] = frame.velocity[joint] = NAN
