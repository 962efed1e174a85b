"""The terrain's swing-phase joint gains (`hlc.posture_scenarios.SwingGains`): what they tell
the LLC at lift-off and touch-down, and a step crossed in lockstep with them (judged on the
plant's truth). Without them the walk's soft joints leave the rear feet dragging 1 mm above the
ground and the same step stops the robot (measured: not crossed in 35 s, docs/ROBOT.md
"Steering")."""

from __future__ import annotations

from typing import Any

from config import load_config
from hlc.judges import judge_for
from hlc.posture_scenarios import (
    TERRAIN_SWING_BANDWIDTH_RAD_S,
    SwingGains,
    bandwidth_stiffness,
    build_posture_scenario,
    scenario_overrides,
)
from kinematics.legs import LegKinematics
from protocol import catalog as cat
from timeline.lockstep import run_lockstep

CFG = load_config(None, list(scenario_overrides("terrain")))
LEGS = LegKinematics(CFG.robot).legs


class Queue:
    """A session's transaction queue, as `SwingGains.follow` uses it."""

    def __init__(self, max_pending: int = 64) -> None:
        self.transactions: list[Any] = []
        self.max_pending = max_pending

    def submit(self, message: Any) -> None:
        self.transactions.append(message)


def test_the_terrain_asks_for_swing_gains_and_the_other_scenarios_do_not() -> None:
    assert CFG.hlc.joints.swing_bandwidth_rad_s == TERRAIN_SWING_BANDWIDTH_RAD_S > 0.0
    assert build_posture_scenario("terrain", CFG).swing_gains is not None
    walk = load_config(None, list(scenario_overrides("walk")))
    assert walk.hlc.joints.swing_bandwidth_rad_s == 0.0
    assert build_posture_scenario("walk", walk).swing_gains is None


def test_a_lift_off_stiffens_that_legs_slow_joints_and_its_touch_down_softens_them() -> None:
    g = CFG.hlc.joints
    gains = SwingGains(CFG, g, LEGS)
    rear = LEGS.index("L3")
    queue = Queue()
    stance = [True] * 6
    gains.follow(stance, queue)  # type: ignore[arg-type]
    assert queue.transactions == []  # every leg already at the set-up's K
    stance[rear] = False
    gains.follow(stance, queue)  # type: ignore[arg-type]
    sent = {m.joint: m for m in queue.transactions}
    names = {CFG.robot.joints[j].name for j in sent}
    assert names == {"L3.bc_beta", "L3.ctf", "L3.ft"}  # that leg's, nobody else's
    b_p = CFG.hlc.airwalk.pneumatic_damping_n_m_s
    for j, m in sent.items():
        assert isinstance(m, cat.Gains) and m.damping == g.damping_n_m_s
        assert m.stiffness == bandwidth_stiffness(g.stiffness_n_m_rad, TERRAIN_SWING_BANDWIDTH_RAD_S,
                                                  g.damping_n_m_s, b_p[j]) > g.stiffness_n_m_rad
    gains.follow(stance, queue)  # type: ignore[arg-type]
    assert len(queue.transactions) == len(sent)  # told once, not every period
    queue.transactions.clear()
    stance[rear] = True
    gains.follow(stance, queue)  # type: ignore[arg-type]
    assert {m.joint: m.stiffness for m in queue.transactions} == dict.fromkeys(sent, g.stiffness_n_m_rad)


def test_a_full_queue_defers_the_gains_to_a_later_period() -> None:
    gains = SwingGains(CFG, CFG.hlc.joints, LEGS)
    full = Queue(max_pending=2)  # a rear leg's three messages do not fit
    lifted = [True] * 6
    lifted[LEGS.index("R3")] = False
    gains.follow(lifted, full)  # type: ignore[arg-type]
    assert full.transactions == []
    roomy = Queue()
    gains.follow(lifted, roomy)  # type: ignore[arg-type]
    assert len(roomy.transactions) == 3


def test_the_swing_gains_carry_the_robot_over_a_step() -> None:
    """18 s of lockstep: standing up (3 s), then walking at a 2 cm step 8 cm ahead of the front
    feet; every foot is past it by about 14.5 s (measured)."""
    cfg = load_config(None, [*scenario_overrides("terrain"), "sim.terrain_steps=[[0.3, 0.02]]"])
    sc = build_posture_scenario("terrain", cfg)
    judge = judge_for(sc)
    run_lockstep(sc.cfg, sc, 18.0, consume=lambda f: None, observe=judge.observe)
    figures = judge.figures()
    assert figures["steps_crossed"] == 1 and not figures["fell"] and figures["success"]
    assert figures["lowest_height_m"] > 0.15 and figures["max_abs_pitch_deg"] < 15.0
