"""Recovery from a sensor fault: a pot glitch mid-walk (a loose connector: 20 ms of readings
1,500 counts off) makes the LLC disable the joint for a jump; the session goes on, so nothing
but the HLC can bring the joint back. It re-arms the joint with ENABLE and re-enters the walk
from the measured state — standing, then walking again — judged on the plant's truth. A fault
that does not pass (a pot at its rail) is re-armed at most `hlc.recovery.sensor_rearms_per_minute`
times, then left disabled, and the HLC says so."""

from __future__ import annotations

import numpy as np

from config import load_config
from hlc.posture_scenarios import REARM_SPACING_S, build_posture_scenario, scenario_overrides
from llc.control.joint_law import FAULT_NONE
from protocol import catalog as cat
from timeline.lockstep import run_lockstep

GLITCH_S = 6.0  # walking since 3.5 s
WITHIN_S = 10.0  # as after a lost link (tests/test_recovery.py)
L1_FT = 4  # joint and pot channel


def _spring(result: object) -> object:
    return result.llc.node.law.spring  # type: ignore[attr-defined]


def test_a_pot_glitch_mid_walk_is_re_armed_and_the_walk_re_entered() -> None:
    glitch = (f"{{channel = {L1_FT}, kind = \"glitch\", time_s = {GLITCH_S}, offset_counts = -1500, "
              "duration_s = 0.02}")
    cfg = load_config(None, [*scenario_overrides("walk"), f"sim.sensors.faults=[{glitch}]"])
    scenario = build_posture_scenario("walk", cfg)
    truth: list[tuple[float, float, float, str]] = []

    def observe(period: int, hal: object) -> None:
        x, _, z, *_ = hal.body_pose()  # type: ignore[attr-defined]
        last = scenario.controller.last
        truth.append(((period + 1) / cfg.llc.pwm_hz, x, z, "-" if last is None else last.plan.phase))

    result = run_lockstep(cfg, scenario, GLITCH_S + WITHIN_S, consume=lambda rec: None, observe=observe)
    t, x, z = (np.array([r[i] for r in truth]) for i in range(3))
    phase = np.array([r[3] for r in truth])
    spring = _spring(result)
    assert spring.fault_counts[L1_FT] >= 1  # type: ignore[attr-defined]  # the glitch faulted the joint
    assert result.hlc.node.llc_faults_seen & cat.FAULT_SENSOR_RANGE  # and the LLC said so
    assert result.llc.session.counters.link_lost == 0  # the session never ended: only the HLC can help
    rows = [r for r in scenario.recoveries if r["cause"] == "sensor fault"]
    assert len(rows) == 1 and not rows[0].get("gave_up"), scenario.recoveries
    assert GLITCH_S <= rows[0]["period"] / cfg.llc.pwm_hz < GLITCH_S + REARM_SPACING_S
    assert all(f == FAULT_NONE for f in spring.faults)  # type: ignore[attr-defined]  # re-armed
    standing = float(np.median(z[(t > 2.5) & (t < 3.5)]))
    after = t > rows[0]["period"] / cfg.llc.pwm_hz
    up = np.flatnonzero(after & (np.abs(z - standing) < 0.015) & (phase == "standing"))
    assert len(up), "never stood again"
    walk = np.flatnonzero((t > t[up[0]]) & (phase == "walking"))
    assert len(walk) and t[walk[0]] <= GLITCH_S + WITHIN_S - 2.0, "never walked again"
    assert x[-1] - x[walk[0]] > 0.05, "walked less than 5 cm after it started again"
    assert float(z[t > GLITCH_S].min()) > 0.5 * standing  # never fell


def test_a_fault_that_does_not_pass_is_re_armed_within_the_budget_then_left() -> None:
    rail = f"{{channel = {L1_FT}, kind = \"saturate_low\", time_s = 3.0}}"
    cfg = load_config(None, [*scenario_overrides("stand"), f"sim.sensors.faults=[{rail}]"])
    budget = cfg.hlc.recovery.sensor_rearms_per_minute
    scenario = build_posture_scenario("stand", cfg)
    result = run_lockstep(cfg, scenario, 3.0 + (budget + 2) * REARM_SPACING_S + 0.5, consume=lambda rec: None)
    rearmed = [r for r in scenario.recoveries if r["cause"] == "sensor fault" and not r.get("gave_up")]
    gave_up = [r for r in scenario.recoveries if r.get("gave_up")]
    assert len(rearmed) == budget and len(gave_up) == 1, scenario.recoveries
    assert "stays disabled" in gave_up[0]["note"]
    assert _spring(result).faults[L1_FT] != FAULT_NONE  # type: ignore[attr-defined]  # left disabled
