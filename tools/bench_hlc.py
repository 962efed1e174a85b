"""`robot3 bench hlc`: the HLC's posture step, and its whole control step.

- `posture_step_us`: `hlc.posture.foot_forces.benchmark`: `PostureController.step` (forward
  kinematics, the somatosensory estimate, the virtual model, the force distribution) with six
  stance legs, each step timed; the median of the repeats' medians. Target: <= 300 us.
- `controller_step_us`: `hlc.controller.HlcController.step` walking (the gait, the posture step
  over the stance legs, the swinging feet's pull, the run-time strain-energy IK of all six legs,
  the set-point counts) on sensor counts of the standing pose with a small wobble; median of
  the repeats' medians. What one HLC period costs (the period is 12.5 ms at 80 Hz). With
  `--set hlc.ik.runtime=network --set hlc.ik.weights=W.json` the IK is the trained network's
  (`hlc.ik.network_ik`); `ik_runtime` says which was measured.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from config import Robot3Config


def controller_benchmark(cfg: Robot3Config, steps: int = 400, repeats: int = 3) -> float:
    """Median `HlcController.step` time (us) of a walking robot (see the module doc)."""
    from hlc.behaviours import GaitBehaviour
    from hlc.controller import HlcController
    from hlc.posture.estimate import reference_footholds, standing_angles
    from kinematics.legs import LegKinematics

    robot = cfg.robot
    kin = LegKinematics(robot)
    ref, q0 = reference_footholds(kin), np.array(standing_angles(kin))
    medians = []
    for _ in range(repeats):
        ctl = HlcController(cfg, GaitBehaviour(ref, cfg.hlc.gait, 0.08, posture=True))
        times = []
        for k in range(steps):
            q = q0 + 0.01 * np.sin(0.05 * k + np.arange(len(q0)))
            raw = [2048] * robot.adc.channels
            for i, jc in enumerate(robot.joints):
                raw[jc.pot_channel] = jc.counts_of_angle(q[i], robot.adc.bits, robot.adc.pot_margin_rad)
            t0 = time.perf_counter()
            ctl.step(raw, k / cfg.llc.pwm_hz, 1.0 / cfg.llc.pwm_hz)
            times.append(time.perf_counter() - t0)
        medians.append(statistics.median(times))
    return 1e6 * statistics.median(medians)


def bench_hlc(cfg: Robot3Config, steps: int = 2000, repeats: int = 3) -> dict[str, Any]:
    from hlc.posture.foot_forces import benchmark

    us = benchmark(cfg.robot, steps=steps, repeats=repeats, quiet=True)
    return {"posture_step_us": us, "posture_steps_per_repeat": steps, "stance_legs": 6,
            "controller_step_us": controller_benchmark(cfg, repeats=repeats),
            "ik_runtime": cfg.hlc.ik.runtime,
            "pwm_period_us": 1e6 / cfg.llc.pwm_hz}
