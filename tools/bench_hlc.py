"""`robot3 bench hlc`: the HLC's posture step, and its whole control step.

- `posture_step_us`: `hlc.posture.foot_forces.benchmark`: `PostureController.step` (forward
  kinematics, the somatosensory estimate, the virtual model, the force distribution) with six
  stance legs, each step timed; the median of the repeats' medians. Target: <= 300 us.
- `controller_step_us`: `hlc.controller.HlcController.step` walking (the gait, the posture step
  over the stance legs, the swinging feet's pull, the run-time strain-energy IK of all six legs,
  the set-point counts) on the sensor frames the HLC gets in the main job: a 10 s lockstep walk
  (`robot3 sim --speed max`: stand up from rest, then walk) is recorded once and replayed into a
  fresh controller per repeat, which must give the recorded commands; median over the walking
  periods of the repeats' medians (`controller_step_us_standing_up`: over the rise). What one
  HLC period costs (the period is 12.5 ms at 80 Hz). The synthetic wobble of the standing pose
  this replaced (no measured foot forces, no contact changes) measured 2 % less: 488 against
  500 µs, in one process. With
  `--set hlc.ik.runtime=network --set hlc.ik.weights=W.json` the IK is the trained network's
  (`hlc.ik.network_ik`); `ik_runtime` says which was measured.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

from config import Robot3Config
from tools.bench_sim import WORKLOAD  # the main job's scenario, the one `bench sim` runs

WORKLOAD_TEXT = ("controller_step_us: the HLC controller's step on the inputs of a lockstep walk as "
                 "`robot3 sim --speed max` runs it (stand up from rest, then the Cruse gait under posture "
                 "control and the IK), recorded once and replayed; the median over the walking periods")


def record_walk(cfg: Robot3Config, seconds: float) -> tuple[list[tuple[tuple[int, ...], float, float]],
                                                           list[tuple[Any, Any]], float]:
    """The HLC controller's inputs (sensor counts, t, dt) and outputs of every period of a
    lockstep walk as `robot3 sim --speed max` runs it (the plant, the line, the LLC), and the
    behaviour's time at which walking starts."""
    from hlc.posture_scenarios import PostureScenario
    from timeline.lockstep import run_lockstep
    from tools.hlc_cmd import build_scenario

    scenario = build_scenario(WORKLOAD, None, cfg)
    assert isinstance(scenario, PostureScenario)
    controller = scenario.controller
    step = controller.step
    inputs: list[tuple[tuple[int, ...], float, float]] = []
    outputs: list[tuple[Any, Any]] = []

    def recording(counts: Any, t: float, dt: float) -> Any:
        inputs.append((tuple(int(c) for c in counts), t, dt))
        out = step(counts, t, dt)
        outputs.append(out)
        return out

    controller.step = recording  # type: ignore[method-assign]
    run_lockstep(cfg, scenario, seconds, consume=lambda _frame: None)
    return inputs, outputs, float(scenario.behaviour.start_s)  # type: ignore[attr-defined]


def controller_benchmark(cfg: Robot3Config, seconds: float = 10.0, repeats: int = 3) -> dict[str, Any]:
    """`HlcController.step` on the walk's own inputs (see the module doc): a lockstep walk is
    recorded once, then replayed into a fresh controller per repeat, each step timed. The
    replay must give the recorded commands (else it is not the workload: RuntimeError). The
    median of the repeats' medians over the walking periods, and over the stand-up's."""
    from hlc.posture_scenarios import PostureScenario
    from tools.hlc_cmd import build_scenario

    inputs, outputs, start_s = record_walk(cfg, seconds)
    walking, rising = [], []
    for _ in range(repeats):
        scenario = build_scenario(WORKLOAD, None, cfg)
        assert isinstance(scenario, PostureScenario)
        step = scenario.controller.step
        times_walk: list[float] = []
        times_rise: list[float] = []
        for (counts, t, dt), expected in zip(inputs, outputs, strict=True):
            t0 = time.perf_counter()
            got = step(counts, t, dt)
            elapsed = time.perf_counter() - t0
            if got != expected:
                raise RuntimeError(f"bench hlc: the replayed walk left the recorded one at t = {t:.4f} s")
            (times_walk if t >= start_s else times_rise).append(elapsed)
        walking.append(statistics.median(times_walk))
        rising.append(statistics.median(times_rise))
    return {"controller_step_us": 1e6 * statistics.median(walking),
            "controller_step_us_standing_up": 1e6 * statistics.median(rising),
            "controller_steps_walking": len(times_walk), "controller_steps_standing_up": len(times_rise)}


def bench_hlc(cfg: Robot3Config, steps: int = 2000, repeats: int = 3) -> dict[str, Any]:
    from hlc.posture.foot_forces import benchmark

    us = benchmark(cfg.robot, steps=steps, repeats=repeats, quiet=True)
    return {"posture_step_us": us, "posture_steps_per_repeat": steps, "stance_legs": 6,
            **controller_benchmark(cfg, repeats=repeats),
            "workload": WORKLOAD, "workload_text": WORKLOAD_TEXT,
            "ik_runtime": cfg.hlc.ik.runtime,
            "pwm_period_us": 1e6 / cfg.llc.pwm_hz}
