"""Straightforward per-tick models of docs/TIMING.md, written from the text and not from
the engines, so that the property tests compare two independent readings of the spec."""

from __future__ import annotations

from collections.abc import Sequence

from config import Robot3Config, build_slot_plan
from llc.laws import Duty
from llc.scheduler import TickScheduler

DutyPlan = Sequence[Sequence[tuple[int, int] | None]]  # per joint: per period (ext, flex) or None


class PlanLaw:
    """Per joint, per period index: (ext, flex) duty or None (disabled); repeats cyclically."""

    def __init__(self, plan: DutyPlan) -> None:
        self.plan = plan
        self.calls: list[tuple[int, int, int]] = []

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        self.calls.append((joint, tick, period))
        seq = self.plan[joint]
        value = seq[period % len(seq)]
        return None if value is None else (float(value[0]), float(value[1]))


def on_ticks(duty: int, n: int) -> int:
    return (duty * n + 50) // 100


def written_masks(sched: TickScheduler, ticks: int) -> list[int]:
    """The mask written at the start of each tick 0..ticks-1 (tick 0 writes the initial 0)."""
    out = [sched.output]
    for tick in range(ticks - 1):
        out.append(sched.step(tick))
    return out


def expected_window_pwm(cfg: Robot3Config, plan: DutyPlan, ticks: int, lead: int) -> list[int]:
    """simple (lead 0) / predicted (lead D): the windows of docs/TIMING.md, period by period."""
    slots = build_slot_plan(cfg)
    n = cfg.llc.ticks_per_period
    masks = [0] * ticks
    for joint, jcfg in enumerate(cfg.robot.joints):
        first = slots.joint_first_period[joint]
        for side, valve in enumerate((jcfg.extensor_valve, jcfg.flexor_valve)):
            period = 0
            previous_enabled = False
            # a period's pretension may start before `ticks` although its law runs after
            while first + period * n + 1 - lead < ticks:
                start = first + period * n  # P: the law runs here
                value = plan[joint][period % len(plan[joint])]
                enabled = value is not None
                duty = value[side] if value is not None else 0
                on = on_ticks(duty, n)
                if lead == 0:
                    lo, hi = start + 1, start + on
                elif previous_enabled:
                    lo = start + 1 - lead
                    hi = start + max(on - lead, 0) if enabled else start
                else:
                    lo, hi = 1, 0  # no pretension was scheduled: nothing this period
                for t in range(max(lo, 0), min(hi, ticks - 1) + 1):
                    masks[t] |= 1 << valve
                previous_enabled = enabled
                period += 1
    return masks


def expected_continuous(cfg: Robot3Config, duty_at: Sequence[Sequence[int]], ticks: int) -> list[int]:
    """continuous: bit for tick k+1 iff (k - phase) mod N < on(duty at tick k), from the
    joint's first period on. `duty_at[valve][k]` is the duty the law gives in tick k."""
    slots = build_slot_plan(cfg)
    n = cfg.llc.ticks_per_period
    masks = [0] * ticks
    for joint, jcfg in enumerate(cfg.robot.joints):
        first = slots.joint_first_period[joint]
        phase = slots.joint_phase[joint]
        for valve in (jcfg.extensor_valve, jcfg.flexor_valve):
            for k in range(first, ticks - 1):
                if (k - phase) % n < on_ticks(duty_at[valve][k], n):
                    masks[k + 1] |= 1 << valve
    return masks


def expected_pfm(cfg: Robot3Config, plan: DutyPlan, ticks: int) -> list[int]:
    """pfm, tick by tick: ends, then acc += duty in force, fire at 100*W; laws set the duty
    in force from the next tick on."""
    slots = build_slot_plan(cfg)
    n = cfg.llc.ticks_per_period
    width = cfg.llc.pfm_pulse_ticks
    threshold = 100 * width
    masks = [0] * ticks
    for joint, jcfg in enumerate(cfg.robot.joints):
        first = slots.joint_first_period[joint]
        for side, valve in enumerate((jcfg.extensor_valve, jcfg.flexor_valve)):
            acc, rate, on, end = 0, 0, False, -1
            for k in range(ticks - 1):
                if on and k == end:
                    on = False
                acc += rate
                if acc >= threshold:
                    acc -= threshold
                    on, end = True, k + width
                if k >= first and (k - first) % n == 0:
                    value = plan[joint][((k - first) // n) % len(plan[joint])]
                    if value is None:
                        rate, on = 0, False
                    else:
                        rate = value[side]
                if on:
                    masks[k + 1] |= 1 << valve
    return masks


def runs(bits: Sequence[bool]) -> list[tuple[int, int]]:
    """(start, length) of each run of True."""
    out: list[tuple[int, int]] = []
    start = -1
    for i, b in enumerate(bits):
        if b and start < 0:
            start = i
        elif not b and start >= 0:
            out.append((start, i - start))
            start = -1
    if start >= 0:
        out.append((start, len(bits) - start))
    return out
