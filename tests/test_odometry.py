"""Leg odometry against the plant's truth, and the strain gages the HLC reads it by, in lockstep.

The foot loads (`hlc.posture.foot_loads`) invert the gages' calibration; the estimate's
distance on a short walk is the truth's within a stated bound with the feet's landings sensed
(`hlc.gait.touchdown_force_n`), and under-reads it by about a third without (the plan's
touch-down, the default: the known limit the sensing is for); a swing ends where its foot meets
the ground, not where it stubs. Each walk is as short as shows it: 3 s of rising and standing,
then 9 s of walking."""

from __future__ import annotations

from typing import Any

import numpy as np

from config import load_config
from hlc.posture.foot_loads import FootLoads
from hlc.posture_scenarios import build_posture_scenario, scenario_overrides
from timeline.lockstep import run_lockstep

WALK_S = 12.0
GAIT_START_S = 3.0  # the walk's rise (1.5 s) and stand (1.5 s)


def walk(*sets: str) -> tuple[list[tuple[float, ...]], list[tuple[float, float]]]:
    """A short walk: the truth's body pose and the estimate's (x, y), every period."""
    cfg = load_config(None, [*scenario_overrides("walk"), *sets])
    sc = build_posture_scenario("walk", cfg)
    poses: list[tuple[float, ...]] = []
    estimates: list[tuple[float, float]] = []

    def observe(period: int, hal: Any) -> None:
        last = sc.controller.last
        if last is not None:
            poses.append(tuple(hal.body_pose()))
            estimates.append((last.estimate.x, last.estimate.y))

    run_lockstep(sc.cfg, sc, WALK_S, consume=lambda f: None, observe=observe)
    return poses, estimates


def walked(poses: list[tuple[float, ...]], estimates: list[tuple[float, float]]) -> tuple[float, float]:
    """(the truth's distance, the estimate's) from the gait's start to the end."""
    start = round(GAIT_START_S * 80)
    p, e = np.array(poses), np.array(estimates)
    return (float(np.hypot(*(p[-1, :2] - p[start, :2]))), float(np.hypot(*(e[-1] - e[start]))))


def test_foot_loads_invert_the_gages_calibration() -> None:
    """Counts made from known leg-frame forces by the calibration's own formula come back."""
    robot = load_config().robot
    loads = FootLoads(robot)
    rng = np.random.default_rng(3)
    f = rng.uniform(-60.0, 60.0, (len(robot.legs), 3))
    counts = np.zeros(robot.adc.channels)
    c = (loads.mid / robot.strain.full_scale_n) * np.array(robot.strain.matrix)
    for i, leg in enumerate(robot.legs):
        counts[list(leg.strain_channels)] = loads.mid + c @ f[i]
    assert np.allclose(loads.forces(counts), f, atol=1e-9)
    assert np.allclose(loads.loads(counts), f[:, 2], atol=1e-9)  # the support: up the coxa


def test_odometry_reads_the_walked_distance_when_the_landings_are_sensed() -> None:
    """Sensed: within 15 % of the truth (measured 0.95 of it on 60 s; the rest is the feet's
    slip in stance, which no foothold sees). The plan's timing: under 0.85 of it (measured
    0.70), the limit this is for."""
    truth, odometry = walked(*walk("hlc.gait.touchdown_force_n=10"))
    assert truth > 0.25  # it walked (measured about 0.4 m in 9 s)
    assert abs(odometry / truth - 1.0) < 0.15, (odometry, truth)
    truth_plan, odometry_plan = walked(*walk())
    assert odometry_plan / truth_plan < 0.85, (odometry_plan, truth_plan)


def test_a_swing_ends_where_the_foot_meets_the_ground_not_where_it_stubs() -> None:
    """`GaitBehaviour.touchdowns`: a loaded swinging foot has landed once its set-point is at
    most `touchdown_margin_m` above it; loaded with the set-point well above (a drag, a stub on
    the way over a riser) it has not; unloaded it has not. A landing past `EARLY_TOUCHDOWN`
    starts the stance at the height the foot landed at (a step's top)."""
    from hlc.behaviours import GaitBehaviour, Senses
    from hlc.posture.estimate import ZERO_ESTIMATE, reference_footholds
    from kinematics.legs import LegKinematics

    cfg = load_config()
    ref = reference_footholds(LegKinematics(cfg.robot))
    b = GaitBehaviour(ref, cfg.hlc.gait, 0.08, posture=True)
    t = 0.0
    while not any(c.swing and c.swing_progress > 0.6 for c in b.commands):
        t += 1 / 80
        plan = b.plan(t, ZERO_ESTIMATE)
    leg = next(i for i, c in enumerate(b.commands) if c.swing and c.swing_progress > 0.6)
    below = plan.feet.copy()
    below[leg, 2] -= 0.03  # the foot 3 cm under its set-point: stubbed or dragged
    step_top = plan.feet.copy()
    step_top[leg, 2] += 0.005  # the foot met a step just above its descending set-point
    loaded = tuple(True for _ in b.commands)
    assert b.touchdowns(Senses(below, loaded))[leg] is False
    assert b.touchdowns(Senses(step_top, tuple(False for _ in b.commands)))[leg] is False
    assert b.touchdowns(Senses(step_top, loaded))[leg] is True
    b.plan(t + 1 / 80, ZERO_ESTIMATE, Senses(step_top, loaded))
    assert not b.commands[leg].swing  # landed early
    assert b.frames[leg].centre[2] == float(step_top[leg, 2])  # the stance at the foot's height
