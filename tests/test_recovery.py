"""Recovery as a user expects: a link lost mid-walk (the emulated line cut for 1 s, lockstep)
trips the LLC's watchdog, every valve vents and the robot sags; when the line is back the HLC
does not resume the plan where it left off but re-enters the walk from the robot's measured
state — rising from the height it measures, standing, then walking — and says so. Judged on
the plant's truth."""

from __future__ import annotations

import numpy as np

from config import load_config
from hlc.posture_scenarios import build_posture_scenario, scenario_overrides
from timeline.lockstep import run_lockstep, summary

CUT = (6.0, 7.0)  # walking since 3.5 s (rise 2 s, then 1.5 s standing)
WITHIN_S = 10.0  # the bound: standing and walking again within 10 simulated seconds


def test_a_line_cut_mid_walk_is_recovered_from_the_measured_state() -> None:
    cfg = load_config(None, list(scenario_overrides("walk")))
    scenario = build_posture_scenario("walk", cfg)
    truth: list[tuple[float, float, float, str, int]] = []  # plant time, x, z, phase, recoveries

    def observe(period: int, hal: object) -> None:
        x, _, z, *_ = hal.body_pose()  # type: ignore[attr-defined]
        last = scenario.controller.last
        truth.append(((period + 1) / cfg.llc.pwm_hz, x, z, "-" if last is None else last.plan.phase,
                      len(scenario.recoveries)))

    result = run_lockstep(cfg, scenario, CUT[1] + WITHIN_S, consume=lambda rec: None, observe=observe,
                          line_cuts=(CUT,))
    t = np.array([r[0] for r in truth])
    x, z = np.array([r[1] for r in truth]), np.array([r[2] for r in truth])
    phase = [r[3] for r in truth]
    # the cut was felt: the watchdog tripped once, both sides began a second session
    assert result.llc.session.counters.link_lost == 1 and result.hlc.session.counters.link_lost == 1
    assert result.llc.session.counters.handshakes == 2 and result.hlc.session.counters.handshakes == 2
    standing = float(np.median(z[(t > 2.5) & (t < 3.5)]))
    walking_before = (t > CUT[0] - 1.0) & (t < CUT[0])
    assert all(phase[i] == "walking" for i in np.flatnonzero(walking_before))
    sagged = float(z[(t >= CUT[0]) & (t < CUT[1] + 1.0)].min())
    assert sagged < standing - 0.03, (sagged, standing)  # valves vented: the body went down
    # ... and re-entered from there: one recovery row, measured at the new session's first step
    # (rising from lying, joints can snap faster than the jump bound: those are re-armed too,
    # tests/test_recovery_sensor.py)
    (row,) = [r for r in scenario.recoveries if r["cause"] == "session 2"]
    assert row["session"] == 2 and row["phase"] == "rising" and row["period"] / cfg.llc.pwm_hz >= CUT[1]
    assert abs(row["height_m"] - sagged) < 0.03
    assert row["lying"] == (row["height_m"] < 0.5 * cfg.hlc.stand.height_m)  # the note says which
    assert result.hlc.summary()["recoveries"] == scenario.recoveries == summary(result)["recoveries"]
    assert scenario.recoveries[0] == row
    after = t >= CUT[1]
    # from the new session's first step: rising, not walking on where it left off
    first = next(i for i, r in enumerate(truth) if r[4] == 1)
    assert set(phase[first:first + 40]) == {"rising"}
    # standing again: within 1.5 cm of the height it stood at, and then walking forward again
    up = np.flatnonzero(after & (np.abs(z - standing) < 0.015) & (np.array(phase) == "standing"))
    assert len(up), "never stood up again"
    walk = np.flatnonzero((t > t[up[0]]) & (np.array(phase) == "walking"))
    assert len(walk), "never walked again"
    assert t[walk[0]] <= CUT[1] + WITHIN_S - 2.0
    assert x[-1] - x[walk[0]] > 0.05, "walked less than 5 cm after it started again"
    assert float(z[after].min()) > 0.5 * standing  # never fell
