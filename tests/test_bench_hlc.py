"""`robot3 bench hlc`'s controller figure is the HLC controller on the walk's own inputs."""

from __future__ import annotations

from typing import Any

import pytest

from config import load_config
from hlc.posture_scenarios import scenario_overrides
from tools import bench_hlc


def test_the_controller_is_timed_on_a_recorded_walk_replayed_to_the_same_commands(
        monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config(None, list(scenario_overrides("walk")))
    recorded = bench_hlc.record_walk(cfg, 4.0)
    inputs, outputs, start_s = recorded
    assert len(inputs) == len(outputs) >= 310  # about a step a period of the 320
    walking = sum(t >= start_s for _, t, _ in inputs)
    assert 40 <= walking <= len(inputs) - 200  # the rise, then walking from start_s
    monkeypatch.setattr(bench_hlc, "record_walk", lambda _cfg, _s: recorded)
    out = bench_hlc.controller_benchmark(cfg, seconds=4.0, repeats=1)
    assert out["controller_steps_walking"] == walking
    assert out["controller_steps_standing_up"] == len(inputs) - walking
    assert 0 < out["controller_step_us"] < 1e6 and 0 < out["controller_step_us_standing_up"] < 1e6
    # a replay that does not give the recorded commands is not the workload: refused
    wrong: list[Any] = list(outputs)
    wrong[len(wrong) // 2] = outputs[0]
    monkeypatch.setattr(bench_hlc, "record_walk", lambda _cfg, _s: (inputs, wrong, start_s))
    with pytest.raises(RuntimeError, match="left the recorded one"):
        bench_hlc.controller_benchmark(cfg, seconds=4.0, repeats=1)
