"""The LLC's time-division tick scheduler: the functional core of the 8 kHz interrupt.

No I/O happens here. The shell (`llc.runner`) does, in every tick k:

    hal.write_outputs(k, sched.output)      # the mask computed in tick k-1
    hal.read_channels(k, sched.channels(k), sched.raw)
    sched.step(k)                           # laws, pulse engine -> sched.output for k+1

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
from llc.errors import SchedulerError
from llc.frames import DISABLED, FrameQueue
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
    def __init__(
        self,
        plan: SlotPlan,
        valve_of_joint: Sequence[tuple[int, int]],
        channels: int,
        engine: PulseEngine,
        law: ControlLaw,
        tick_hz: int,
        frame_queue: int = 64,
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
        all_channels = tuple(range(channels))
        if self._every_tick:
            self._slot_channels = tuple(all_channels for _ in range(self.n))
        else:
            self._slot_channels = plan.slot_channels
        self._starting = plan.joints_starting_at()
        self._first = plan.joint_first_period
        self._all_joints = tuple(range(len(self.valve_of_joint)))
        capacity = sum(len(chs) for chs in self._slot_channels)
        self.frames = FrameQueue(frame_queue, self.n, capacity, engine.valves)
        self._all_disabled = [DISABLED] * engine.valves
        self._frame = self.frames.filling
        self._frame.tick_hz = tick_hz

    @classmethod
    def from_config(cls, cfg: Robot3Config, law: ControlLaw) -> TickScheduler:
        plan = build_slot_plan(cfg)
        valve_of_joint = [(j.extensor_valve, j.flexor_valve) for j in cfg.robot.joints]
        engine = make_engine(cfg.llc.pulse_scheme, plan, valve_of_joint, cfg.robot.valves,
                             cfg.llc.open_delay_ticks, cfg.llc.pfm_pulse_ticks)
        return cls(plan, valve_of_joint, cfg.robot.adc.channels, engine, law,
                   cfg.llc.tick_hz, cfg.llc.frame_queue)

    @property
    def samples_every_tick(self) -> bool:
        return self._every_tick

    @property
    def max_channels_per_slot(self) -> int:
        return max(len(chs) for chs in self._slot_channels)

    def channels(self, tick: int) -> tuple[int, ...]:
        """The channels to sample in `tick`. Real-time."""
        return self._slot_channels[tick % self.n]

    def step(self, tick: int) -> int:
        """Everything tick `tick` computes; returns the mask for tick+1. Real-time."""
        n = self.n
        slot = tick % n
        frame = self._frame
        if slot == 0:
            frame.first_tick = tick
            frame.samples = 0
            frame.duty[:] = self._all_disabled
        frame.valve_mask[slot] = self.output
        chans = self._slot_channels[slot]
        if chans:
            raw = self.raw
            i = frame.samples
            for ch in chans:
                frame.adc_channel[i] = ch
                frame.adc_raw[i] = raw[ch]
                frame.adc_tick[i] = slot
                i += 1
            frame.samples = i

        engine = self.engine
        engine.begin_tick(tick)
        joints = self._all_joints if self._every_tick else self._starting[slot]
        for joint in joints:
            first = self._first[joint]
            if tick >= first:
                self._run_law(joint, tick, (tick - first) // n)
        self.output = engine.end_tick(tick) & self._enabled_mask

        self.counters.ticks += 1
        if slot == n - 1:
            self.counters.frames += 1
            self._frame = self.frames.push()
            self._frame.tick_hz = self.tick_hz
        return self.output

    def estop(self) -> None:
        """All valves de-energized from the next write on, every pending pulse forgotten,
        and nothing energized again until `release()`. Safe to call between ticks."""
        self._enabled_mask = 0
        self.engine.clear()
        self.output = 0

    def release(self) -> None:
        self._enabled_mask = (1 << self.engine.valves) - 1

    def _run_law(self, joint: int, tick: int, period: int) -> None:
        counters = self.counters
        counters.law_runs += 1
        ext, flex = self.valve_of_joint[joint]
        engine = self.engine
        try:
            duty = self.law.duty(joint, tick, period, self.raw)
        except Exception:
            # a faulty law never drives a valve: the joint is off for this period
            counters.law_errors += 1
            duty = None
        record = self._frame.duty  # what the log shows was commanded (issue 5)
        if duty is None:
            engine.disable(tick, ext)
            engine.disable(tick, flex)
            record[ext] = record[flex] = DISABLED
            return
        record[ext] = q_ext = self._quantise(duty[0])
        record[flex] = q_flex = self._quantise(duty[1])
        engine.set_duty(tick, ext, q_ext)
        engine.set_duty(tick, flex, q_flex)

    def _quantise(self, value: float) -> int:
        """Whole percent, halves up; NaN/inf/garbage -> 0 (counted), out of range clamped."""
        try:
            if 0.0 <= value <= 100.0:
                return int(value + 0.5)
        except TypeError:
            self.counters.bad_duty += 1
            return 0
        if value != value or math.isinf(value):
            self.counters.bad_duty += 1
            return 0
        self.counters.clamped_duty += 1
        return 0 if value < 0.0 else 100
