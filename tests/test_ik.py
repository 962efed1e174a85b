"""hlc.ik: minimum actuator strain energy IK (seed chapter 5): the SRM of section 5.4 and
Robot 3's legs (quasi-static with joint limits, Eqs. 37-40; exact MMP, Eqs. 46-51)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from config import load_config
from hlc.ik.equilibrium import equilibrium_residual, range_stiffness
from hlc.ik.srm import Srm, distance_to_polyline, srm_study
from hlc.ik.strain_energy import (
    IKError,
    closed_form_rear,
    leg_models,
    mmp,
    quasi_static,
    solve_mmp,
    solve_quasi_static,
)
from tools.cli import main

CFG = load_config()
LEGS = leg_models(CFG.robot)
SRM = Srm()
LOCI = SRM.trace_loci()
# targets from joint angles 10..90 % into each range: the quasi-static method can miss targets at
# the workspace fringe (a stretched leg, ft at its limit), as the seed notes in section 5.8
UNIT = st.lists(st.floats(0.1, 0.9), min_size=5, max_size=5)


def _target(leg_name: str, u: list[float]) -> np.ndarray:
    leg = LEGS[leg_name]
    q = leg.lower + (leg.upper - leg.lower) * np.array(u[: leg.n])
    return leg.fk(q)


# ---- the SRM (section 5.4, Figures 15-17) -------------------------------------------------------
def test_srm_loci_primary_through_the_unloaded_position_and_a_secondary_with_ja_singularity() -> None:
    primary, secondary = LOCI["primary"], LOCI["secondary"]
    assert np.min(np.linalg.norm(primary - SRM.p.bar, axis=1)) < 1e-12
    assert len(secondary) > 50
    assert np.min(np.linalg.norm(secondary - SRM.p.bar, axis=1)) > 0.5  # a separate locus
    for pts in (primary, secondary):
        assert max(abs(SRM.phi(t)) for t in pts) < 1e-10  # Eq. (33)
        assert all(SRM.inside(t) for t in pts)
        assert max(SRM.equilibrium_residual(t) for t in pts) < 1e-9  # Eq. (25) along both loci
    assert len(LOCI["ja_singular"]) == 1  # Figure 16's arrow
    assert abs(SRM.det_ja(LOCI["ja_singular"][0])) < 1e-6
    assert all(abs(SRM.det_ja(t)) > 1e-6 for t in primary[5:-5])  # integrable along the primary


def test_srm_mmp_path_stays_on_the_primary_locus() -> None:
    path = SRM.mmp_path(2000)
    assert SRM.fk(path[-1]) == pytest.approx(-1.0, abs=1e-3)
    assert distance_to_polyline(path, LOCI["primary"]).max() < 1e-3
    assert max(abs(SRM.phi(t)) for t in path) < 2e-3
    # Euler steps of Eq. (49): the deviation falls with the step, first order
    coarse = distance_to_polyline(SRM.mmp_path(200), LOCI["primary"]).max()
    fine = distance_to_polyline(path, LOCI["primary"]).max()
    assert 5.0 < coarse / fine < 20.0


def test_srm_figure_17_methods() -> None:
    qs, seraji, minvel = SRM.quasi_static_path(), SRM.seraji_path(), SRM.min_velocity_path()
    primary = LOCI["primary"]
    # the quasi-static method leaves the primary locus at first, then settles on it (Eq. 38)
    assert distance_to_polyline(qs, primary).max() > 0.05
    assert distance_to_polyline(qs[-1:], primary)[0] < 1e-3
    assert SRM.fk(qs[-1]) == pytest.approx(-1.0, abs=0.03)
    assert distance_to_polyline(seraji[-1:], primary)[0] < 1e-4  # clamped to phi = 0
    assert SRM.fk(seraji[-1]) == pytest.approx(-1.0, abs=1e-6)
    # the minimum joint-space velocity pseudoinverse reaches x = -1 off every equilibrium
    assert SRM.fk(minvel[-1]) == pytest.approx(-1.0, abs=1e-4)
    assert distance_to_polyline(minvel[-1:], primary)[0] > 0.1
    assert SRM.equilibrium_residual(minvel[-1]) > 0.1


def test_study_ik_srm_json_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "ik-srm", "--json", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    fig = json.loads(out[0])
    assert fig["mmp"]["max_deviation_from_primary_rad"] < 1e-3
    assert fig["mmp"]["max_equilibrium_residual"] < 1e-3
    assert fig["methods"]["mmp"]["ends_on"] == "primary"
    assert fig["methods"]["quasi_static"]["ends_on"] == "primary"
    assert fig["methods"]["min_joint_velocity"]["ends_on"] == "neither"
    assert fig["params"]["theta_bar"] == [math.pi / 2, -math.pi / 2]
    assert len(fig["ja_singular"]) == 1
    assert (tmp_path / "ik-srm.png").stat().st_size > 10_000
    assert fig == srm_study()  # deterministic


# ---- Robot 3's legs -----------------------------------------------------------------------------
def test_leg_models_dofs_and_range_scaled_stiffness() -> None:
    assert {name: leg.n for name, leg in LEGS.items()} == {
        "L1": 5, "R1": 5, "L2": 4, "R2": 4, "L3": 3, "R3": 3}
    for leg in LEGS.values():
        half = (leg.upper - leg.lower) / 2
        assert np.allclose(0.5 * leg.k * half**2, 0.5)  # same energy to drive any joint to a limit
        assert np.allclose(leg.k, range_stiffness(leg.lower, leg.upper))
        # at the unloaded position every method returns the midranges
        p = leg.fk(leg.q_mr)
        assert np.allclose(quasi_static(leg, p).q, leg.q_mr, atol=1e-7) or not leg.redundant
        assert np.allclose(mmp(leg, p).q, leg.q_mr, atol=1e-7)


@pytest.mark.parametrize("leg_name", list(LEGS))
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(u=UNIT)
def test_quasi_static_reaches_targets_within_limits_in_equilibrium(leg_name: str, u: list[float]) -> None:
    leg = LEGS[leg_name]
    target = _target(leg_name, u)
    sol = quasi_static(leg, target)
    assert np.linalg.norm(leg.fk(sol.q) - target) < 1e-6
    assert sol.converged and sol.within_limits and leg.within(sol.q)
    # Eq. (25) over the joints not held at a limit
    jac = leg.jacobian(sol.q)
    free = ~np.array(sol.at_limit)
    res = equilibrium_residual(jac, leg.k, sol.q - leg.q_mr, free)
    assert res < 1e-8 * max(1.0, float(np.linalg.norm(leg.k * (sol.q - leg.q_mr))))
    assert np.allclose(solve_quasi_static(leg, target), sol.q)


@pytest.mark.parametrize("leg_name", list(LEGS))
@settings(max_examples=12, deadline=None)
@given(u=UNIT)
def test_mmp_reaches_targets_in_equilibrium_and_agrees_with_quasi_static(leg_name: str,
                                                                        u: list[float]) -> None:
    leg = LEGS[leg_name]
    target = _target(leg_name, u)
    sol = mmp(leg, target)
    assert sol.converged and np.linalg.norm(leg.fk(sol.q) - target) < 1e-6
    assert sol.equilibrium_residual < 1e-8 * max(1.0, float(np.linalg.norm(leg.k * (sol.q - leg.q_mr))))
    qs = quasi_static(leg, target)
    if sol.within_limits and not any(qs.at_limit):
        # seed section 5.8: inside the reachable joint space both find the primary-locus solution
        assert np.allclose(sol.q, qs.q, atol=1e-6)
    assert np.allclose(solve_mmp(leg, target), sol.q)


def test_quasi_static_holds_joints_at_their_limits() -> None:
    leg = LEGS["L1"]
    # a target whose minimum energy solution (MMP, no limits) leaves the range
    rng = np.random.default_rng(7)
    found = 0
    for _ in range(200):
        q = leg.lower + (leg.upper - leg.lower) * rng.random(leg.n)
        target = leg.fk(q)
        free = mmp(leg, target)
        if not free.converged or free.within_limits:
            continue
        sol = quasi_static(leg, target)
        assert sol.converged and leg.within(sol.q)
        assert any(sol.at_limit)
        assert leg.strain_energy(sol.q) >= leg.strain_energy(free.q) - 1e-12
        found += 1
        if found == 3:
            break
    assert found == 3


def test_quasi_static_simulation_respects_limits_from_a_limit_start() -> None:
    leg = LEGS["L2"]
    q0 = leg.upper.copy()
    target = leg.fk(leg.lower + 0.3 * (leg.upper - leg.lower))
    sol = quasi_static(leg, target, q0)
    assert sol.converged and leg.within(sol.q)


def test_rear_closed_form_and_unreachable_targets() -> None:
    for name in ("L3", "R3"):
        leg = LEGS[name]
        q = leg.lower + 0.37 * (leg.upper - leg.lower)
        cands = closed_form_rear(leg, leg.fk(q))
        assert any(np.allclose(c, q, atol=1e-9) for c in cands)
        for c in cands:
            assert np.allclose(leg.fk(c), leg.fk(q), atol=1e-12)
    far = np.array([0.0, 2.0, 0.0])
    for leg in LEGS.values():
        with pytest.raises(IKError):
            solve_quasi_static(leg, far)
        assert not quasi_static(leg, far).converged
