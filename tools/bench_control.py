"""`robot3 bench control`: what the LLC's full control law adds to the worst tick.

The tick scheduler alone (no HAL, no plant: the pot readings are a moving synthetic signal, so
the velocity filter, both valve sides and the limit ramp all work) stepped tick by tick, each
`step()` timed, twice in the same run, interleaved frame by frame so both see the same minute:

- `disabled`: every joint disabled (the law returns None): the scheduler's own cost;
- `full`: `llc.control.commanded.CommandedLaw` as the LLC daemon builds it, every joint in
  position + feed-forward with coactivation, the lead compensator and positive load feedback
  on, foot forces given (tau = -J^T F), moment arms and feed-forward from the background table
  (stepped once per frame, outside the timed ticks, as the link thread does).

Per slot (the tick's position in the PWM frame; the worst slot starts the most joints'
periods) the median and p99 step time of each; the law's addition is full minus disabled,
reported for the worst slot. Target: <= 40 us.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

from config import Robot3Config
from config.slots import build_slot_plan
from llc.control.commanded import CommandedLaw
from llc.control.joint_law import MODE_POSITION_FF
from llc.control.strain import LegLoadFeedback
from llc.scheduler import TickScheduler


class _Disabled:
    def duty(self, joint: int, tick: int, period: int, raw: object) -> None:
        return None


def _full_law(cfg: Robot3Config) -> CommandedLaw:
    law = CommandedLaw.from_config(cfg)
    n = len(cfg.robot.joints)
    law.coactivation = [30.0] * n
    assert law.lead is not None
    for j in range(n):
        law.lead.enable(j, True)
    modes = [MODE_POSITION_FF] * n
    setpoints = [j.min_rad * 0.4 + j.max_rad * 0.6 for j in cfg.robot.joints]
    law.publish_position(modes, setpoints, [(20.0, 0.5, 0.3)] * n)
    feedback = law.spring.load_feedback
    if isinstance(feedback, LegLoadFeedback):  # positive load feedback on for every joint too
        for j in range(n):
            feedback.set_gain(j, 0.5)
    law.set_foot_forces([0.0, 0.0, 20.0] * len(cfg.robot.legs))
    assert law.background is not None
    return law


def bench_control(cfg: Robot3Config, frames: int = 400, repeats: int = 3) -> dict[str, Any]:
    plan = build_slot_plan(cfg)
    n = plan.ticks_per_period
    laws = {"disabled": _Disabled(), "full": _full_law(cfg)}
    scheds = {name: TickScheduler.from_config(cfg, law) for name, law in laws.items()}  # type: ignore[arg-type]
    times: dict[str, list[list[int]]] = {name: [[] for _ in range(n)] for name in scheds}
    pots = [(j.pot_channel, (1 << cfg.robot.adc.bits) // 2 + 37 * k) for k, j in enumerate(cfg.robot.joints)]
    ns = time.perf_counter_ns
    tick = {name: 0 for name in scheds}
    for frame in range(frames * repeats):
        wobble = 40 * ((frame % 9) - 4)  # a moving reading, within any jump limit
        for name, sched in scheds.items():
            raw = sched.raw
            for ch, mid in pots:
                raw[ch] = mid + wobble
            rows = times[name]
            step = sched.step
            t = tick[name]
            for slot in range(n):
                t0 = ns()
                step(t)
                rows[slot].append(ns() - t0)
                t += 1
            tick[name] = t
            while (rec := sched.frames.pop()) is not None:
                sched.frames.release(rec)
            law = laws[name]
            if isinstance(law, CommandedLaw):
                law.step_background(raw)  # the link thread's work between frames
    full_law = laws["full"]
    assert isinstance(full_law, CommandedLaw)
    faults = [f for f in full_law.spring.faults if f]
    starting = plan.joints_starting_at()
    per_slot: dict[str, list[dict[str, float]]] = {}
    for name, rows in times.items():
        per_slot[name] = [{"median_us": statistics.median(r) / 1e3,
                           "p99_us": sorted(r)[int(0.99 * len(r))] / 1e3} for r in rows]
    added_median = [per_slot["full"][s]["median_us"] - per_slot["disabled"][s]["median_us"] for s in range(n)]
    added_p99 = [per_slot["full"][s]["p99_us"] - per_slot["disabled"][s]["p99_us"] for s in range(n)]
    worst = max(range(n), key=lambda s: added_median[s])
    return {
        "joints": len(cfg.robot.joints),
        "ticks_per_period": n,
        "most_joints_starting_in_one_tick": max(len(js) for js in starting),
        "worst_slot": worst,
        "joints_starting_in_worst_slot": len(starting[worst]),
        "law_added_worst_tick_us": added_median[worst],
        "law_added_worst_tick_p99_us": max(added_p99),
        "tick_worst_slot_full_median_us": per_slot["full"][worst]["median_us"],
        "tick_worst_slot_disabled_median_us": per_slot["disabled"][worst]["median_us"],
        "tick_median_us_disabled": statistics.median(s["median_us"] for s in per_slot["disabled"]),
        "target_us": 40.0,
        "law_faults": len(faults),
        "frames_timed": frames * repeats,
    }
