"""The steering scenarios in lockstep on the simulated robot, judged on the plant's truth: a turn
goes the way it is commanded, the square and the terrain run and are judged. Each run is as
short as shows it (the robot stands up from rest for 3 s first); the full scenarios' figures
are in docs/FIGURES.md."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from config import load_config
from hlc.behaviours import GaitBehaviour
from hlc.judges import JUDGES, judge_for
from hlc.missions import QUARTER, Hold, Mission, Turn
from hlc.posture.estimate import reference_footholds
from hlc.posture_scenarios import (
    SWING_S,
    TERRAIN_STEPS,
    WALK_SPEED_M_S,
    PostureScenario,
    build_posture_scenario,
    scenario_overrides,
    with_gait,
)
from kinematics.legs import LegKinematics
from timeline.lockstep import run_lockstep


def run(sc: PostureScenario, seconds: float) -> tuple[dict[str, Any], list[tuple[float, ...]]]:
    """The scenario for `seconds` of lockstep: its judge's figures and the truth's body poses."""
    judge = judge_for(sc)
    poses: list[tuple[float, ...]] = []

    def observe(period: int, hal: Any) -> None:
        judge.observe(period, hal)
        poses.append(tuple(hal.body_pose()))

    run_lockstep(sc.cfg, sc, seconds, consume=lambda f: None, observe=observe)
    return judge.figures(), poses


def test_the_steering_scenarios_are_judged_and_the_terrain_is_laid_unless_set() -> None:
    assert {"turn", "square", "terrain"} <= set(JUDGES)
    for name in ("turn", "square", "terrain"):
        figures = JUDGES[name].FIGURES
        assert "fell" in figures and "success" in figures and JUDGES[name].PRIMARY in figures
    assert load_config().sim.terrain_steps == ()  # the key's own default: flat
    assert load_config(None, list(scenario_overrides("terrain"))).sim.terrain_steps == TERRAIN_STEPS
    mine = load_config(None, [*scenario_overrides("terrain"), "sim.terrain_steps=[[0.3, 0.01]]"])
    assert mine.sim.terrain_steps == ((0.3, 0.01),)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_turn_in_place_turns_the_way_it_is_commanded_on_the_truth(sign: float) -> None:
    """8 s: 3 s standing up, then the turn's ramp and 4 s at its rate. The `turn` scenario's own
    plan turns left first; turning right is the same plan mirrored."""
    cfg = load_config(None, list(scenario_overrides("turn")))
    if sign > 0:
        sc = build_posture_scenario("turn", cfg)
    else:
        gait = dataclasses.replace(cfg.hlc.gait, swing_duration_s=SWING_S)
        ref = reference_footholds(LegKinematics(cfg.robot))
        st = cfg.hlc.stand
        sc = PostureScenario(with_gait(cfg, gait), "turn", lambda: GaitBehaviour(
            ref, gait, WALK_SPEED_M_S, height=st.height_m, posture=True, start_s=st.rise_s + 1.5,
            rise_s=st.rise_s, name="turn", limits=cfg.hlc.command,
            pilot=Mission(cfg.hlc.steer, (Turn(-QUARTER), Hold(2.0), Turn(QUARTER), Hold(2.0)))))
    figures, poses = run(sc, 8.0)
    turned = math.degrees(poses[-1][5] - poses[0][5])
    assert sign * turned > 20.0, turned  # measured: about 25 deg by 8 s (0.15 rad/s from 3.75 s)
    moved = math.hypot(poses[-1][0] - poses[0][0], poses[-1][1] - poses[0][1])
    assert moved < 0.12  # in place: from lying to standing and turning (measured 0.08 m)
    estimate = sc.controller.last.estimate if sc.controller.last else None
    assert estimate is not None and sign * estimate.yaw > math.radians(15.0)  # and the HLC saw it so
    assert not figures["fell"] and figures["success"] and figures["reached"] is None  # no turn settled yet
    assert sc.behaviour.limiter.refused == 0  # type: ignore[attr-defined]


def test_the_square_walks_its_first_side_and_is_judged() -> None:
    cfg = load_config(None, list(scenario_overrides("square")))
    figures, poses = run(build_posture_scenario("square", cfg), 7.0)
    assert poses[-1][0] - poses[0][0] > 0.08  # along its first side, +x (measured 0.2 m)
    assert not figures["fell"] and figures["success"] and not figures["done"]
    assert figures["gap_m"] is None and figures["reached"] is None and "why" in figures


def test_the_terrain_walks_onto_its_first_step_and_is_judged() -> None:
    """10 s: the front feet reach the first 2 cm step (13 cm ahead of them) by about 7.5 s."""
    cfg = load_config(None, list(scenario_overrides("terrain")))
    figures, poses = run(build_posture_scenario("terrain", cfg), 10.0)
    assert not figures["fell"] and figures["success"] and figures["reached"] is None
    assert [s["x_m"] for s in figures["steps"]] == [x for x, _ in TERRAIN_STEPS]
    assert figures["steps_crossed"] == 0  # the rear feet are not past the first yet
    assert figures["lowest_height_m"] > 0.15 and figures["max_abs_pitch_deg"] < 20.0
    assert max(p[0] for p in poses) > 0.15
