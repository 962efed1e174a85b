"""The HLC's posture scenarios: the run-time IK, the behaviours, the controller, the judges, and
a short end-to-end `stand` from rest on the simulated robot."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from hlc.behaviours import GaitBehaviour, Plan, PushupBehaviour, StandBehaviour
from hlc.controller import HlcController
from hlc.figures import ShoveJudge, distance_to_polyline
from hlc.gait.cruse import neighbour_pairs
from hlc.ik.equilibrium import equilibrium_residual
from hlc.ik.strain_energy import leg_models
from hlc.ik.tracker import BodyIK, LegTracker
from hlc.judges import JUDGES, judge_for
from hlc.posture.estimate import ZERO_ESTIMATE, BodyEstimator, reference_footholds, standing_angles
from hlc.posture.virtual_model import Target
from hlc.posture_scenarios import (
    POSTURE_SCENARIOS,
    SHOVE_S,
    PostureScenario,
    build_posture_scenario,
    scenario_overrides,
    shove_schedule,
)
from kinematics.legs import LegKinematics
from protocol import catalog as cat
from protocol.params import COACTIVATION_BASE, FF_LEAD_BASE, INTEGRAL_BASE, VELOCITY_FF_BASE
from timeline.lockstep import run_lockstep

CFG = load_config()
KIN = LegKinematics(CFG.robot)
MODELS = leg_models(CFG.robot)
REF = reference_footholds(KIN)
Q0 = np.array(standing_angles(KIN))
FEET0 = KIN.foot_positions(Q0)


# ---- the run-time IK ---------------------------------------------------------------------------
@pytest.mark.parametrize("leg", ["L1", "L2", "L3"])
def test_tracker_follows_a_slow_path_on_the_equilibrium(leg: str) -> None:
    i = KIN.legs.index(leg)
    model = MODELS[leg]
    tracker = LegTracker(model, Q0[list(KIN.joint_index[i])])
    for s in np.linspace(0.0, 1.0, 41):  # 8 cm forward and 3 cm down, 2 mm steps
        target = FEET0[i] + np.array([-0.04 + 0.08 * s, 0.0, -0.03 * s])
        res = tracker.solve(target)
        assert res.reached and res.error_m < 1e-6
        assert model.within(res.q)
        if not any(res.held) and model.redundant:  # the minimum strain energy posture: Eq. (25)
            assert equilibrium_residual(model.jacobian(res.q), model.k, res.q - model.q_mr) < 1e-6


def test_tracker_holds_a_joint_at_its_limit_and_never_leaves_the_range() -> None:
    model = MODELS["L1"]
    tracker = LegTracker(model)
    far = FEET0[0] + np.array([0.0, 0.5, 0.0])  # half a metre sideways: out of reach
    res = tracker.solve(far)
    assert not res.reached and tracker.misses == 1
    assert model.within(res.q)
    with pytest.raises(ValueError, match="finite"):
        tracker.solve([math.nan, 0.0, 0.0])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-0.03, 0.03), min_size=3, max_size=3))
def test_tracker_stays_inside_the_joint_range_for_any_nearby_target(offset: list[float]) -> None:
    model = MODELS["L2"]
    tracker = LegTracker(model, Q0[list(KIN.joint_index[2])])
    res = tracker.solve(FEET0[2] + np.array(offset))
    assert model.within(res.q)
    assert res.reached == (res.error_m <= 5e-4)


# ---- behaviours ---------------------------------------------------------------------------------
def test_stand_rises_smoothly_from_where_the_body_starts() -> None:
    b = StandBehaviour(REF, height=0.20, rise_s=1.5)
    start = ZERO_ESTIMATE.__class__(0.0, 0.0, 0.14, 0.0, 0.0, 0.0)
    heights = [b.plan(t, start).target.height for t in np.arange(0.0, 2.0, 1 / 80)]
    assert heights[0] == pytest.approx(0.14) and heights[-1] == pytest.approx(0.20)
    assert all(b2 >= b1 for b1, b2 in itertools.pairwise(heights))
    plan = b.plan(1.0, start)
    assert plan.posture and all(plan.stance)
    np.testing.assert_allclose(plan.feet[:, 2], -plan.target.height)


def test_pushups_dip_by_the_depth_and_count() -> None:
    b = PushupBehaviour(REF, height=0.20, depth_m=0.035, period_s=3.0, count=5)
    t = np.arange(b.start_s, b.end_s, 1 / 80)
    h = np.array([b.target_height(x) for x in t])
    assert h.max() == pytest.approx(0.20) and h.min() == pytest.approx(0.165, abs=1e-5)
    assert b.target_height(b.end_s + 1.0) == pytest.approx(0.20)


def test_gait_never_swings_two_neighbours_and_its_feet_move_continuously() -> None:
    b = GaitBehaviour(REF, CFG.hlc.gait, 0.15, posture=True, start_s=0.5)
    est = ZERO_ESTIMATE
    last = None
    swings = 0
    for t in np.arange(0.0, 12.0, 1 / 80):
        plan = b.plan(float(t), est)
        swing = [not s for s in plan.stance]
        swings += sum(swing)
        for i, j in neighbour_pairs():
            assert not (swing[i] and swing[j])
        if last is not None:
            step = float(np.max(np.linalg.norm(plan.feet - last, axis=1)))
            assert step < 0.02  # a swing peaks at 11 mm a period; a jump to the AEP would be 12 cm
        last = plan.feet
    assert swings > 0


# ---- the controller ----------------------------------------------------------------------------
def counts_at(q: np.ndarray) -> list[int]:
    raw = [2048] * CFG.robot.adc.channels + [0] * (cat.CHANNELS - CFG.robot.adc.channels)  # the frame's spare
    adc = CFG.robot.adc
    for j, jc in enumerate(CFG.robot.joints):
        raw[jc.pot_channel] = jc.counts_of_angle(q[j], adc.bits, adc.pot_margin_rad)
    return raw


def test_controller_commands_the_weight_and_set_points_of_the_standing_pose() -> None:
    ctl = HlcController(CFG, StandBehaviour(REF, 0.20, 0.0))
    forces, setpoints = ctl.step(counts_at(Q0), 0.0, 1 / 80)
    fz = np.array(forces.force).reshape(6, 3)[:, 2]
    assert fz.sum() == pytest.approx(CFG.hlc.posture.weight_n, rel=0.05)  # standing still: the weight
    assert len(setpoints.position) == 24 and all(0 <= c <= 4095 for c in setpoints.position)
    q_set = ctl.last.q_set if ctl.last else None
    assert q_set is not None
    np.testing.assert_allclose(KIN.foot_positions(q_set), ctl.last.plan.feet, atol=1e-6)


def test_air_walking_sends_no_foot_forces() -> None:
    cfg = load_config(None, ["hlc.gait.swing_stiffness_n_m=0", "hlc.gait.swing_damping_n_s_m=0"])
    ctl = HlcController(cfg, GaitBehaviour(REF, cfg.hlc.gait, 0.15, posture=False))
    forces, _ = ctl.step(counts_at(Q0), 0.0, 1 / 80)
    assert forces.force == (0.0,) * 18


# ---- the scenarios ----------------------------------------------------------------------------
class Recorder:
    """An HlcSession's transaction queue, as far as the scenarios use it: `max_pending` at most
    (the real session raises OverflowError beyond); `answer(n)` completes the oldest n."""

    def __init__(self, max_pending: int = 64) -> None:
        self.submitted: list[object] = []
        self.transactions: list[object] = []
        self.max_pending = max_pending

    def submit(self, message: object) -> None:
        if len(self.transactions) >= self.max_pending:
            raise OverflowError("full")
        self.submitted.append(message)
        self.transactions.append(message)

    def answer(self, n: int) -> None:
        del self.transactions[:n]


def test_a_session_gets_gains_then_enable_then_coactivation() -> None:
    sc = build_posture_scenario("stand", CFG)
    rec = Recorder()
    sc.on_session(rec)  # type: ignore[arg-type]
    gains, enable, *params = rec.submitted
    assert isinstance(gains, cat.Gains) and gains.joint == cat.JOINT_ALL
    assert gains.stiffness == CFG.hlc.joints.stiffness_n_m_rad
    assert isinstance(enable, cat.Enable) and enable.mode == cat.MODE_POSITION_FF
    assert [p.param_id for p in params] == [COACTIVATION_BASE + j for j in range(24)]  # type: ignore[attr-defined]


def test_the_airwalk_set_up_goes_out_whole_as_the_queue_frees() -> None:
    # 2 + 24 coactivations + 24 x (GAINS, B_v, K_i, t_L) = 122 transactions, the queue holds 64:
    # the rest must follow as answers come (a silent drop once lost the rear legs' integrals)
    cfg = load_config(None, list(scenario_overrides("airwalk")))
    sc = build_posture_scenario("airwalk", cfg)
    rec = Recorder(max_pending=64)
    sc.on_session(rec)  # type: ignore[arg-type]
    assert len(rec.submitted) == 64 and sc.setup_pending == 122 - 64
    for period in range(10):
        rec.answer(20)
        sc.commands(period, None)
    assert sc.setup_pending == 0 and len(rec.submitted) == 122
    air = cfg.hlc.airwalk
    by_id = {m.param_id: m.value for m in rec.submitted if isinstance(m, cat.ParamSet)}
    per_joint = [m for m in rec.submitted if isinstance(m, cat.Gains) and m.joint != cat.JOINT_ALL]
    assert len(per_joint) == 24
    for j, b_p in enumerate(air.pneumatic_damping_n_m_s):
        b = cfg.hlc.joints.damping_n_m_s
        k = max(air.stiffness_n_m_rad, air.bandwidth_rad_s * (b_p + b))
        assert per_joint[j].joint == j and per_joint[j].stiffness == pytest.approx(k)
        assert by_id[VELOCITY_FF_BASE + j] == pytest.approx(b_p + b)
        assert by_id[INTEGRAL_BASE + j] == pytest.approx(air.integral_per_s * k)
        assert by_id[FF_LEAD_BASE + j] == pytest.approx(air.ff_lead_s)
    rear = next(j for j, jc in enumerate(cfg.robot.joints) if jc.name == "L3.bc_beta")
    assert per_joint[rear].stiffness > 5 * air.stiffness_n_m_rad  # the slow joints get stiffer springs
    # a new session starts the set-up over
    again = Recorder(max_pending=200)
    sc.on_session(again)  # type: ignore[arg-type]
    assert len(again.submitted) == 122


def test_every_contract_scenario_builds_and_says_what_the_plant_needs() -> None:
    for name in POSTURE_SCENARIOS:
        cfg = load_config(None, list(scenario_overrides(name)))
        assert isinstance(build_posture_scenario(name, cfg), PostureScenario)
    assert "sim.suspended=true" in scenario_overrides("airwalk")
    payload = load_config(None, list(scenario_overrides("payload")))
    assert payload.sim.payload_kg == 13.6 and payload.hlc.posture.payload_kg == 13.6  # plant and HLC
    assert payload.hlc.posture.supported_n == pytest.approx(133.4 + 13.6 * 9.81)
    assert load_config(None, list(scenario_overrides("shove"))).sim.shoves[0][2] == pytest.approx(40.0)


# ---- the judges ------------------------------------------------------------------------------
def test_distance_to_a_polyline_by_hand() -> None:
    line = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    pts = np.array([[0.5, 0.3, 0.0], [2.0, 0.5, 0.0], [-1.0, 0.0, 0.0], [0.5, 0.0, 0.4]])
    np.testing.assert_allclose(distance_to_polyline(pts, line), [0.3, 1.0, 1.0, 0.4])


def test_shove_judge_measures_the_return_and_the_cop() -> None:
    sc = build_posture_scenario("shove", load_config(None, list(scenario_overrides("shove"))))
    judge = ShoveJudge(sc)
    t0, _, fy, _, _ = shove_schedule()[0]
    assert list(sc.cfg.sim.shoves[0]) == [t0, 0.0, fy, 0.0, SHOVE_S]  # the judge reads the plant's
    for t in np.arange(0.0, t0 + 2.6, 1 / 80):
        dt = t - t0
        y = 0.02 * math.exp(-dt / 0.2) * math.sin(10 * dt) if dt >= 0 else 0.0  # back within 6 mm early
        # the COP sits at -0.01 (a perceived lean) and moves +0.05 toward the shove
        cop = -0.01 + (0.05 * math.copysign(1.0, fy) if 0 <= dt < 0.3 else 0.0)
        judge.rows.append((t - 0.05, 0.0, y, 0.2, 0.0, 0.0, 0.0, 0.0, cop, t))  # behaviour, plant time
    f = judge.figures()
    assert len(f["shoves"]) == 1 and f["shoves"][0]["cop_toward_shove"]
    assert f["shoves"][0]["cop_y_change_m"] == pytest.approx(0.05 * math.copysign(1.0, fy))
    assert 0.0 < f["return_s_max"] < 0.5 and f["reached"]
    cop_y = judge.rows.array()[:, 8]
    cop_y[:] = -0.01 - (cop_y + 0.01)  # the COP moves away
    assert not judge.figures()["reached"]


def test_fell_and_success_on_the_stand_and_the_walk_by_hand() -> None:
    """A stand held at 0.21 m succeeds; sagging below half the standing height once risen is a
    fall (rising from the ground is not); a walk succeeds when it keeps the target's pace."""
    stand = judge_for(build_posture_scenario("stand", load_config(None, list(scenario_overrides("stand")))))
    for k in range(320):  # 4 s: rising from 0.08 m over the first 1.5 s, then level at 0.21
        t = k * 0.0125
        stand.rows.append((t, 0.0, 0.0, 0.08 + 0.13 * min(t / 1.5, 1.0), 0.0, 0.0, 0.0, 0.0, 0.0, t))
    f = stand.figures()
    assert f["fell"] is False and f["success"] is True and f["reached"] is True
    stand.rows.array()[-10:, 3] = 0.09  # dropped at the end
    f = stand.figures()
    assert f["fell"] is True and f["success"] is False

    walk = judge_for(build_posture_scenario("walk", load_config(None, list(scenario_overrides("walk")))))
    start = walk.scenario.behaviour.start_s  # type: ignore[attr-defined]
    for k in range(round((start + 10.0) * 80)):  # 10 s of walking at 0.03 m/s: above 1.5 m per 60 s
        t = k * 0.0125
        x = 0.03 * max(0.0, t - start)
        walk.rows.append((t, x, 0.0, 0.21, 0.0, 0.0, 0.0, 0.0, 0.0, t))
    f = walk.figures()
    assert f["reached"] is None and f["fell"] is False and f["success"] is True
    walk.rows.array()[:, 1] *= 0.5  # 0.015 m/s: below the pace
    assert walk.figures()["success"] is False


# ---- end to end --------------------------------------------------------------------------------
def test_stand_from_rest_on_the_simulated_robot() -> None:
    """The robot lies on the ground with its valves vented (sim.rest_s), then the HLC stands it
    up through the link and holds it: the CI's short end-to-end run."""
    cfg = load_config(None, list(scenario_overrides("stand")))
    sc = build_posture_scenario("stand", cfg)
    judge = judge_for(sc)
    rows: list[float] = []
    result = run_lockstep(cfg, sc, 4.0, consume=lambda f: None,
                          observe=lambda p, hal: (judge.observe(p, hal), rows.append(hal.body_pose()[2])))
    assert rows[0] < 0.16  # at rest: well below standing
    f = judge.figures()
    assert f["reached"], f
    assert 0.19 < f["height_end_m"] < 0.23 and f["max_abs_roll_deg"] < 5 and f["max_abs_pitch_deg"] < 5
    # every transaction the scenario sent was acknowledged: its set-up all went out, none
    # failed and none is still waiting for its answer
    session = result.hlc.session
    assert sc.setup_pending == 0 and not session.transactions and session.counters.txn_failed == 0
    assert session.counters.txn_ok >= 2  # at least the GAINS and the ENABLE
    assert result.llc.session.counters.link_lost == 0 and result.hlc.node.llc_faults_seen == 0
    assert result.valves_safe_at_end


def test_robot3_sim_prints_the_scenarios_figures(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from tools.cli import main

    assert main(["sim", "--scenario", "stand", "--speed", "max", "--duration", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "stand" and out["watchdog_trips"] == 0
    # the rear legs start from rest ~2 cm short of the rise's first targets (inside their joint
    # range): the tracker gives their nearest postures while the body rises, never after
    ik = out["ik"]
    assert ik["runtime"] == "tracker" and ik["misses"] > 0
    assert set(ik["misses_by_leg"]) <= {"L3", "R3"} and set(ik["misses_by_phase"]) == {"rising"}
    assert out["figures"]["reached"] and out["figures"]["height_end_m"] > 0.19


# ---- walking: leg odometry and the swinging feet -------------------------------------------------
def test_odometry_follows_the_body_over_planted_feet_through_a_step() -> None:
    """The body walks 10 cm forward over feet planted in the world while one leg lifts and is
    put down 10 cm further on: with foothold tracking the estimate's x follows the body; with
    the seed's all-feet rule it falls back when the stepping foot moves."""
    world = np.hstack([REF, np.full((6, 1), -0.20)])  # planted feet, body at x = 0
    tracking, seed_rule = BodyEstimator(KIN, track_footholds=True), BodyEstimator(KIN)
    ik = BodyIK.for_robot(CFG.robot, KIN.joint_index, Q0)
    body_x = 0.0
    for k in range(41):
        body_x = 0.0025 * k
        feet = world.copy()
        feet[:, 0] -= body_x  # where the planted feet are in the body frame
        stance = [True] * 6
        if 10 <= k < 20:  # L1 swings: lifted, carried 10 cm forward in the world
            stance[0] = False
            feet[0, 0] += 0.10 * (k - 9) / 10
            feet[0, 2] += 0.03
        elif k >= 20:
            feet[0, 0] += 0.10
        q, _ = ik.solve(feet)
        est_t = tracking.step(q, stance)[0]
        est_s = seed_rule.step(q, stance)[0]
    assert est_t.x == pytest.approx(body_x, abs=1e-6)
    assert abs(est_s.x - body_x) > 0.01  # the seed's rule: the stepped foot pulls it back


def test_swinging_feet_get_a_cartesian_pull_and_stance_feet_the_posture_forces() -> None:
    b = GaitBehaviour(REF, CFG.hlc.gait, 0.15, posture=True, start_s=0.0)
    ctl = HlcController(CFG, b)
    k, d = CFG.hlc.gait.swing_stiffness_n_m, CFG.hlc.gait.swing_damping_n_s_m
    previous = None
    for step in range(200):  # until some leg swings (the joints held still at the standing pose)
        plan_before = ctl.last.plan.feet.copy() if ctl.last else None
        forces, _ = ctl.step(counts_at(Q0), step / 80, 1 / 80)
        plan = ctl.last.plan if ctl.last else None
        previous = plan_before
        if plan is not None and not all(plan.stance) and step > 2:
            break
    assert plan is not None and not all(plan.stance) and previous is not None
    f = np.array(forces.force).reshape(6, 3)
    assert ctl.last is not None
    feet = KIN.foot_positions(ctl.last.q)  # held still: the foot velocity is 0, the set-point's is its change
    swinging = 0
    for i, stance in enumerate(plan.stance):
        if not stance:  # the entry is minus the force on the foot: k (p_set - p) + d v_set
            swinging += 1
            expected = k * (plan.feet[i] - feet[i]) + d * (plan.feet[i] - previous[i]) * 80
            np.testing.assert_allclose(-f[i], expected, rtol=1e-9, atol=1e-9)
        else:
            assert f[i, 2] > 0.0  # stance legs carry the body
    assert swinging


def test_air_walking_uses_no_cartesian_pull_and_walking_the_configured_one() -> None:
    air = build_posture_scenario("airwalk", load_config(None, list(scenario_overrides("airwalk"))))
    walk = build_posture_scenario("walk", load_config(None, list(scenario_overrides("walk"))))
    assert air.controller._k_swing == 0.0 and air.controller._d_swing == 0.0
    assert walk.controller._k_swing == CFG.hlc.gait.swing_stiffness_n_m
    assert air.gains.stiffness_n_m_rad == 20.0


def test_a_logged_stand_replays_into_the_hlc_and_the_llc_exactly(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from tools.cli import main

    run = tmp_path / "stand"
    assert main(["sim", "--scenario", "stand", "--speed", "max", "--duration", "2", "--log", str(run)]) == 0
    capsys.readouterr()
    assert main(["replay", str(run), "--into", "hlc"]) == 0  # exit 1 on any difference
    assert "0 frames differ" in capsys.readouterr().out
    assert main(["replay", str(run), "--into", "llc"]) == 0


def test_walk_stands_up_and_moves_forward_without_falling() -> None:
    """The walk scenario's first seconds in CI: up from rest, then 3 s of walking (the full
    figure, 60 s, is `robot3 sim --scenario walk --speed max --duration 63`)."""
    cfg = load_config(None, list(scenario_overrides("walk")))
    sc = build_posture_scenario("walk", cfg)
    judge = judge_for(sc)
    result = run_lockstep(cfg, sc, 6.0, consume=lambda f: None, observe=judge.observe)
    f = judge.figures()
    assert not f["fell"] and f["walking_s"] == pytest.approx(3.0, abs=0.1)
    assert f["travel_m"] > 0.05, f  # 0.08 m/s commanded
    assert result.llc.session.counters.link_lost == 0 and result.hlc.node.llc_faults_seen == 0


@pytest.mark.parametrize("name", ["stand", "shove", "payload", "airwalk", "walk"])
@pytest.mark.parametrize("seconds", ["0.0125", "1"])
def test_every_scenario_prints_its_figures_however_short_the_run(name: str, seconds: str,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """One period, or a second (the air-walk within its first gait cycle, the walk before it
    walks): figures that say so, never a traceback."""
    import json

    from tools.cli import main

    assert main(["sim", "--scenario", name, "--speed", "max", "--duration", seconds, "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)["figures"]
    assert figures["reached"] in (True, False, None)
    # the contract's two verdicts, at any duration (`robot3 sweep` counts them)
    assert isinstance(figures["fell"], bool) and isinstance(figures["success"], bool)
    assert set(figures) <= set(JUDGES[name].FIGURES)  # every figure declared: a column of runs.csv


def test_a_walk_that_ends_before_walking_is_reported_not_judged_and_not_a_fall() -> None:
    """`robot3 sim --duration 2` ends while the robot is still standing up: nothing walked, and
    the rise (height climbing from the ground) is no fall; a body that tipped is one. With no
    period judged at all (one period), no figure raises."""
    cfg = load_config(None, list(scenario_overrides("walk")))
    judge = judge_for(build_posture_scenario("walk", cfg))
    assert judge.figures()["fell"] is False  # no rows: nothing raises
    start = judge.scenario.behaviour.start_s  # type: ignore[attr-defined]
    for k in range(100):  # rising from 0.14 m to 0.21 m, level
        t = k * 0.0125
        judge.rows.append((t, 0.0, 0.0, 0.14 + 0.0007 * k, 0.01, 0.02, 0.0, 0.0, 0.0, t))
    assert start > 100 * 0.0125
    f = judge.figures()
    assert f["fell"] is False and f["reached"] is None and "before the walk began" in f["why"]
    assert f["walking_s"] == 0.0 and f["travel_m"] == 0.0 and f["max_abs_pitch_deg"] < 2.0
    judge.rows.array()[-1, 5] = math.radians(35.0)  # pitched over
    assert judge.figures()["fell"] is True


def test_a_new_session_starts_the_scenario_over() -> None:
    """A link lost and found again (or an e-stop released) means the LLC vented the valves and
    the robot sagged: the scenario must rise again from where the body is, not jump to the old
    targets (and a gait must not step the whole gap at once)."""
    sc = build_posture_scenario("stand", CFG)
    session = Recorder()
    sc.on_session(session)  # type: ignore[arg-type]
    standing = cat.SensorFrame(tick=0, counts=tuple(counts_at(Q0)))
    for period in range(200):  # 2.5 s: risen and standing
        sc.commands(period, standing)
    assert sc.controller.last is not None and sc.controller.last.plan.phase == "standing"
    first = sc.behaviour
    ik = BodyIK.for_robot(CFG.robot, KIN.joint_index, Q0)
    sagged_q, _ = ik.solve(np.hstack([REF, np.full((6, 1), -0.15)]))  # the body 15 cm up
    sagged = cat.SensorFrame(tick=0, counts=tuple(counts_at(sagged_q)))
    sc.on_session(session)  # type: ignore[arg-type]
    assert len(session.submitted) == 2 * (2 + 24)  # gains, enable, coactivation again
    sc.commands(400, sagged)  # 2.5 s of link loss later
    last = sc.controller.last
    assert sc.behaviour is not first and last is not None
    assert last.t == 0.0 and last.plan.phase == "rising"
    assert last.plan.target.height == pytest.approx(0.15, abs=0.005)  # from where the body is


# ---- the controller's hoisted and float paths held to the code they replaced, bit for bit -------

@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(0, (1 << CFG.robot.adc.bits) - 1), min_size=CFG.robot.adc.channels,
                max_size=CFG.robot.adc.channels),
       st.lists(st.floats(-4.0, 4.0), min_size=len(CFG.robot.joints), max_size=len(CFG.robot.joints)))
def test_controller_angles_and_counts_are_the_configs_to_the_bit(raw: list[int], q: list[float]) -> None:
    """`HlcController.joint_angles` is `RobotConfig.joint_angles`, `setpoint_counts` is
    `protocol.setpoints.counts_of`, bit for bit and count for count (beyond the ranges too)."""
    from protocol.setpoints import counts_of

    ctl = HlcController(CFG, StandBehaviour(REF))
    assert np.array_equal(ctl.joint_angles(tuple(raw)), np.array(CFG.robot.joint_angles(raw)))
    lo, hi = [j.min_rad for j in CFG.robot.joints], [j.max_rad for j in CFG.robot.joints]
    assert ctl.setpoint_counts(np.array(q)) == counts_of(np.array(q), lo, hi)


def _reference_swing_forces(state: dict[str, Any], k: float, d: float, feet: np.ndarray, plan: Plan,
                            forces: tuple[float, ...], dt: float) -> tuple[float, ...]:
    """`HlcController._swing_forces` as it was, on arrays (`state` its last feet and targets)."""
    last_feet, last_targets = state.get("feet"), state.get("targets")
    vel = (feet - last_feet) / dt if last_feet is not None and dt > 0 else np.zeros_like(feet)
    state["feet"] = feet
    target_vel = (plan.feet - last_targets) / dt if last_targets is not None and dt > 0 \
        else np.zeros_like(feet)
    state["targets"] = np.array(plan.feet, dtype=np.float64)
    if plan.posture and all(plan.stance):
        return forces
    out = np.array(forces, dtype=np.float64).reshape(-1, 3)
    for i, stance in enumerate(plan.stance):
        if plan.posture and stance:
            continue
        out[i] = -(k * (plan.feet[i] - feet[i]) + d * (target_vel[i] - vel[i]))
    return tuple(out.reshape(-1).tolist())


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans(), st.sampled_from([(0.0, 0.0), (150.0, 4.0)]))
def test_swing_forces_on_floats_are_the_arrays_to_the_bit(seed: int, posture: bool,
                                                         gains: tuple[float, float]) -> None:
    """`HlcController._swing_forces` (floats) against the array code it replaced, over periods
    with legs in and out of stance, air-walking (no posture, zero gains: the signs of zeros)
    and a zero dt."""
    rng = np.random.default_rng(seed)
    ctl = HlcController(CFG, StandBehaviour(REF))
    ctl._k_swing, ctl._d_swing = gains
    state: dict[str, Any] = {}
    for p in range(12):
        feet = KIN.foot_positions(Q0) + rng.normal(0.0, 0.01, (6, 3))
        targets = KIN.foot_positions(Q0) + rng.normal(0.0, 0.01, (6, 3))
        stance = tuple(bool(b) for b in rng.random(6) < (1.0 if p % 4 == 0 else 0.6))
        plan = Plan(Target(), stance, targets, posture, "test")
        forces = tuple(rng.normal(0.0, 20.0, 18).tolist()) if posture else (0.0,) * 18
        dt = 0.0 if p == 5 else 1 / 80
        got = ctl._swing_forces(feet, plan, forces, dt)
        want = _reference_swing_forces(state, *gains, feet, plan, forces, dt)
        assert np.array_equal(np.array(got), np.array(want))
        assert np.array_equal(np.signbit(got), np.signbit(want))
