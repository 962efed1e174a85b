"""hlc.ik.network_ik: the HLC's set-points through the trained network (hlc.ik.runtime = "network")."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from config import load_config
from config.errors import ConfigError
from hlc.behaviours import StandBehaviour
from hlc.controller import HlcController
from hlc.ik import network, tables
from hlc.ik.network import NetworkFileError
from hlc.ik.network_ik import REACH_TOL_M, NetworkBodyIK
from hlc.ik.strain_energy import leg_models
from hlc.posture.estimate import reference_footholds, standing_angles
from kinematics.legs import LegKinematics
from tools.cli import main

CFG = load_config()
LEGS = leg_models(CFG.robot)
KIN = LegKinematics(CFG.robot)
Q0 = np.array(standing_angles(KIN))


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Small networks (an 8 x 8 x 4 cm box about each standing foot, a 2 cm grid: accurate at
    its points, a few mm between them), the right legs mirrored."""
    nets = {}
    for name in ("L1", "L2", "L3"):
        c = tables.standing_foot(LEGS[name])
        box = tables.WorkspaceBox((float(c[0]), float(c[1]), float(c[2])), (0.04, 0.04, 0.02))
        table = tables.build_table(LEGS[name], 0.02, box=box)
        nets[name] = network.train(table, iterations=40, starts=2, start_iterations=5, seed=3,
                                   kinematics=LEGS[name].batch, true_iterations=10).net
        nets["R" + name[1:]] = nets[name].mirrored("R" + name[1:])
    path = tmp_path_factory.mktemp("ik") / "w.json"
    network.save({n: network.stamped(nets[n], LEGS[n]) for n in LEGS}, path)
    return path


def _ik(weights: Path) -> NetworkBodyIK:
    return NetworkBodyIK.for_robot(CFG.robot, str(weights), KIN.joint_index, Q0)


def test_the_network_puts_the_feet_where_asked_inside_its_workspace(weights: Path) -> None:
    ik = _ik(weights)
    feet = KIN.foot_positions(Q0) + np.array([0.02, -0.02, 0.0])  # a point of every leg's grid
    q, results = ik.solve(feet)
    assert len(results) == 6 and all(r.reached for r in results) and ik.misses == 0
    np.testing.assert_allclose(KIN.foot_positions(q), feet, atol=1e-3)
    nets = network.load(weights)
    for i, name in enumerate(LEGS):  # the set-point is the network's own output there
        np.testing.assert_allclose(q[list(KIN.joint_index[i])], nets[name].forward(feet[i]), atol=1e-12)


def test_set_points_stay_inside_the_joint_range_and_far_targets_count_as_misses(weights: Path) -> None:
    ik = _ik(weights)
    feet = KIN.foot_positions(Q0)
    feet[0] += (0.0, 0.25, 0.20)  # far outside the small box: the network extrapolates wildly
    q, results = ik.solve(feet)
    lo = np.array([j.min_rad for j in CFG.robot.joints])
    hi = np.array([j.max_rad for j in CFG.robot.joints])
    assert np.all(q >= lo) and np.all(q <= hi)
    assert not results[0].reached and results[0].error_m > REACH_TOL_M and ik.misses == 1
    assert all(r.reached for r in results[1:])
    feet[1] = np.nan
    with pytest.raises(ValueError, match="R1: foot target must be finite"):
        ik.solve(feet, legs=[1])


def test_only_the_asked_legs_move(weights: Path) -> None:
    ik = _ik(weights)
    feet = KIN.foot_positions(Q0) + 0.01
    q, results = ik.solve(feet, legs=[2])
    assert len(results) == 1
    moved = np.flatnonzero(q != Q0)
    assert set(moved.tolist()) <= set(KIN.joint_index[2]) and len(moved) > 0


def test_the_controller_takes_its_set_points_from_the_network_when_configured(weights: Path) -> None:
    cfg = load_config(None, ["hlc.ik.runtime=network", f"hlc.ik.weights={weights}"])
    ctl = HlcController(cfg, StandBehaviour(reference_footholds(KIN), 0.20, 0.0))
    assert isinstance(ctl.ik, NetworkBodyIK)
    raw = [2048] * cfg.robot.adc.channels
    for j, jc in enumerate(cfg.robot.joints):
        raw[jc.pot_channel] = jc.counts_of_angle(Q0[j], cfg.robot.adc.bits, cfg.robot.adc.pot_margin_rad)
    ctl.step(raw, 0.0, 1 / 80)
    assert ctl.last is not None
    np.testing.assert_allclose(KIN.foot_positions(ctl.last.q_set), ctl.last.plan.feet, atol=1e-3)
    assert 0.0 < ctl.last.ik_error_max_m < 1e-3  # the network's error, not the tracker's 1e-7


def test_the_network_runtime_is_validated_where_it_enters(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigError, match=r"needs ik\.weights"):
        load_config(None, ["hlc.ik.runtime=network", "hlc.ik.weights="])  # (the packaged config has one)
    with pytest.raises(ConfigError, match=r"ik\.runtime must be one of tracker, network"):
        load_config(None, ["hlc.ik.runtime=mlp"])
    missing = tmp_path / "none.json"
    code = main(["sim", "--scenario", "stand", "--speed", "max", "--duration", "1",
                 "--set", "hlc.ik.runtime=network", "--set", f"hlc.ik.weights={missing}"])
    err = capsys.readouterr().err
    assert code == 2 and "none.json: not found" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_network_trained_for_another_joint_range_is_refused(weights: Path, tmp_path: Path) -> None:
    doc = json.loads(weights.read_text())
    assert doc["legs"]["L1"]["lower_rad"] == LEGS["L1"].lower.tolist()  # the file says its range
    assert doc["legs"]["R3"]["upper_rad"] == LEGS["R3"].upper.tolist()
    narrowed = tmp_path / "narrowed.json"
    doc["legs"]["L2"]["upper_rad"][1] -= 0.1  # as if the table had been built for another range
    narrowed.write_text(json.dumps(doc))
    with pytest.raises(NetworkFileError, match=r"leg L2 was trained for the joint range .* retrain it"):
        NetworkBodyIK.for_robot(CFG.robot, str(narrowed), KIN.joint_index, Q0)
    for leg in doc["legs"].values():  # a file that does not say: refused too (ik eval still reads it)
        del leg["lower_rad"], leg["upper_rad"]
    narrowed.write_text(json.dumps(doc))
    assert set(network.load(narrowed)) == set(LEGS)
    with pytest.raises(NetworkFileError, match="does not say which joint range"):
        NetworkBodyIK.for_robot(CFG.robot, str(narrowed), KIN.joint_index, Q0)
