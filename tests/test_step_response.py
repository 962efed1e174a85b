"""The spring law closing the loop on the virtual Robot 3 (sim_backend/step_response.py,
sim_backend/joint_study.py): figures computed right, and the lead doing what Figure 41 says."""

from __future__ import annotations

import math

import pytest

from config import load_config
from sim_backend.calibration import tables_from
from sim_backend.step_response import (
    SEED_LEAD,
    StepSetup,
    _figures,
    damping_ratio,
    reachable_stiffness,
    step_response,
)
from sim_backend.valve_stand import measure_curves

# the study's plant: passive damping as the seed's Figure 40 system (sim_backend.joint_study)
CFG = load_config(None, ["sim.suspended=true", "sim.pneumatics.damping_n_m_s=0.3"])


@pytest.fixture(scope="module")
def curves():  # type: ignore[no-untyped-def]
    grid = list(range(0, 101, 4))
    return tables_from(grid, measure_curves(CFG, grid))


def test_damping_ratio_inverts_the_second_order_overshoot() -> None:
    for zeta in (0.2, 0.5, 0.7):
        overshoot = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta * zeta))
        assert damping_ratio(overshoot) == pytest.approx(zeta)
    assert damping_ratio(16.3) == pytest.approx(0.5, abs=1e-3)
    assert damping_ratio(0.0) == 1.0


def test_figures_of_a_hand_made_response() -> None:
    t = [0.1 * k for k in range(1, 21)]
    y = [0.0, 2.0, 5.0, 9.0, 11.0, 12.0, 11.0] + [10.0] * 13  # settles at 10, peaks at 12
    rise, overshoot, error = _figures(t, y, 10.0, 5)
    assert rise == pytest.approx(0.4 - 0.2)  # 10 % (1.0) first reached at 0.2 s, 90 % at 0.4 s
    assert overshoot == pytest.approx(20.0)
    assert error == pytest.approx(0.0)
    assert _figures(t, [-v for v in y], 10.0, 5)[0] is None  # the wrong way: no rise time


def test_the_law_steps_the_joint_both_ways_and_the_run_is_deterministic(curves) -> None:  # type: ignore[no-untyped-def]
    up = step_response(CFG, StepSetup(stiffness=8.0), curves)
    assert up.settled and up.rise_time_s is not None and up.rise_time_s < 0.3
    assert up.faulted == ()  # the soft hold keeps every other joint fault-free
    assert abs(up.steady_state_error_deg) < 2.0
    down = step_response(CFG, StepSetup(stiffness=8.0, step_deg=-10.0), curves)
    assert down.settled and min(down.angle_deg) < -9.0  # the flexor side drives it back
    again = step_response(CFG, StepSetup(stiffness=8.0), curves)
    assert again.angle_deg == up.angle_deg
    with pytest.raises(ValueError, match=r"no joint 'L9\.ctf'"):
        step_response(CFG, StepSetup(joint="L9.ctf"))


def test_lead_damps_what_p_alone_rings_at_the_same_stiffness(curves) -> None:  # type: ignore[no-untyped-def]
    plain = step_response(CFG, StepSetup(stiffness=11.0), curves)
    lead = step_response(CFG, StepSetup(stiffness=11.0, lead=SEED_LEAD), curves)
    assert lead.damping_ratio is not None and lead.damping_ratio >= 0.5
    assert plain.damping_ratio is None or plain.damping_ratio < lead.damping_ratio
    assert lead.overshoot_pct < plain.overshoot_pct


def test_without_passive_damping_p_control_limit_cycles(curves) -> None:  # type: ignore[no-untyped-def]
    undamped = load_config(None, ["sim.suspended=true", "sim.pneumatics.damping_n_m_s=0"])
    res = step_response(undamped, StepSetup(stiffness=11.0), curves)
    assert not res.settled and res.damping_ratio is None


def test_reachable_stiffness_stops_at_the_first_failure_and_bisects(curves) -> None:  # type: ignore[no-untyped-def]
    best, runs = reachable_stiffness(CFG, StepSetup(), (4.0, 16.0, 45.0), curves, refine=1)
    ks = [r.setup.stiffness for r in runs]
    assert ks[:2] == [4.0, 16.0]  # 16 rings under P alone: the sweep stops there
    assert len(ks) == 3 and ks[2] == pytest.approx(8.0)  # one bisection of [4, 16]
    assert best in (4.0, pytest.approx(8.0))
