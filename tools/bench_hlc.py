"""`robot3 bench hlc`: the HLC's posture step (issue 7).

`hlc.posture.controller.benchmark`: `PostureController.step` (forward kinematics, the
somatosensory estimate, the virtual model, the force distribution) with six stance legs,
each step timed; the median of the repeats' medians. Target: <= 300 us in Python.
"""

from __future__ import annotations

from typing import Any

from config import Robot3Config


def bench_hlc(cfg: Robot3Config, steps: int = 2000, repeats: int = 3) -> dict[str, Any]:
    from hlc.posture.controller import benchmark

    us = benchmark(cfg.robot, steps=steps, repeats=repeats, quiet=True)
    return {"posture_step_us": us, "posture_steps_per_repeat": steps, "stance_legs": 6}
