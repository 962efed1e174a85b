"""The IK network shipped for the packaged Robot 3 (`config/robot3_ik.json`): up to
date with the packaged config, in the package data, refused where used when it was trained for
other legs, never read by the tracker; `hlc.ik.weights` resolved from its config file's folder."""

from __future__ import annotations

import fnmatch
import json
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from config import load_config
from config.loader import packaged_config_dir, packaged_config_text
from hlc.behaviours import StandBehaviour
from hlc.controller import HlcController
from hlc.ik import network, network_ik
from hlc.ik.network import NetworkFileError
from hlc.ik.network_ik import REACH_TOL_M, NetworkBodyIK
from hlc.ik.strain_energy import leg_models
from hlc.ik.tracker import BodyIK
from hlc.posture.estimate import reference_footholds, standing_angles
from kinematics import geometry
from kinematics.legs import LegKinematics
from tools import ik_cmd
from tools.cli import main

ROOT = Path(__file__).resolve().parents[1]
CFG = load_config()
KIN = LegKinematics(CFG.robot)
Q0 = np.array(standing_angles(KIN))
SHIPPED = network.shipped_path()
RETRAIN = "retrain with `robot3 ik train --out config/robot3_ik.json` (about 10-20 minutes)"
MAX_BYTES = 300_000


@pytest.fixture(autouse=True)
def _own_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """`robot3 ik` caches its tables in the user's cache folder: the tests use one of their own."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))


def test_the_shipped_network_was_trained_for_the_packaged_config() -> None:
    legs = leg_models(CFG.robot)
    try:
        nets = network.load(SHIPPED, expect_kinds={n: leg.kinds for n, leg in legs.items()})
        network.check_trained_for(SHIPPED, nets, legs)
    except NetworkFileError as exc:
        pytest.fail(f"the packaged config (or the leg model's code) changed since {SHIPPED.name} was "
                    f"trained: {exc}\n{RETRAIN}")


def test_the_packaged_config_names_the_shipped_network_and_the_package_data_holds_it() -> None:
    assert CFG.hlc.ik.weights == str(SHIPPED) and CFG.hlc.ik.runtime == "tracker"
    assert resources.files("config").joinpath(network.SHIPPED).is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert any(fnmatch.fnmatch(network.SHIPPED, pattern) for pattern in data["config"])
    size = SHIPPED.stat().st_size
    assert size < MAX_BYTES, f"{SHIPPED} is {size} bytes, expected under {MAX_BYTES}"
    assert not list(packaged_config_dir().glob("*.npz"))  # no table caches in the package


def test_the_shipped_network_drives_the_feet_with_the_packaged_config() -> None:
    ik = NetworkBodyIK.for_robot(CFG.robot, CFG.hlc.ik.weights, KIN.joint_index, Q0)
    feet = KIN.foot_positions(Q0) + np.array([0.03, -0.02, 0.01])
    q, results = ik.solve(feet)
    assert all(r.reached for r in results) and max(r.error_m for r in results) < REACH_TOL_M
    np.testing.assert_allclose(KIN.foot_positions(q), feet, atol=REACH_TOL_M)


def _narrowed_l1() -> list[str]:
    """--set making L1.bc_beta's range 0.05 rad narrower than the network was trained for."""
    return [f"robot.joints.1.max_rad={CFG.robot.joints[1].max_rad - 0.05}"]


def test_ik_eval_refuses_a_network_trained_for_another_joint_range(
        capsys: pytest.CaptureFixture[str]) -> None:
    sets = [a for item in _narrowed_l1() for a in ("--set", item)]
    assert main(["ik", "eval", *sets, "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(SHIPPED) in err and "leg L1 was trained for the joint range" in err
    assert "1.0472" in err and "0.9972" in err and "robot3 ik train --out ik_weights.json" in err


def test_ik_eval_refuses_a_network_trained_for_other_link_lengths(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    longer = replace(geometry.LEG_GEOMETRY[3], femur_m=0.17)  # the rear legs' femur 1 cm longer
    monkeypatch.setitem(geometry.LEG_GEOMETRY, 3, longer)
    assert main(["ik", "eval", "--json"]) == 2
    err = capsys.readouterr().err
    assert f"IK network file {SHIPPED}: leg L3 was trained for the link lengths (coxa, femur, tibia) " \
           "[0.1, 0.16, 0.19] m, the config's are [0.1, 0.17, 0.19] m; it is the network shipped" in err


def test_the_network_runtime_refuses_a_stale_network_naming_the_leg(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = load_config(None, _narrowed_l1())
    with pytest.raises(NetworkFileError) as exc:
        NetworkBodyIK.for_robot(cfg.robot, cfg.hlc.ik.weights, KIN.joint_index, Q0)
    # the cause alone (not the stiffnesses etc. that follow from it), and no advice to overwrite
    # the package's network with one for another config
    assert str(exc.value) == (
        f"IK network file {SHIPPED}: leg L1 was trained for the joint range "
        "[-0.6981, -0.3491, -0.8727, -0.1745, 0.5236]..[0.6981, 1.0472, 0.5236, 1.7453, 2.618] rad, "
        "the config's is [-0.6981, -0.3491, -0.8727, -0.1745, 0.5236]..[0.6981, 0.9972, 0.5236, 1.7453, "
        "2.618] rad; it is the network shipped for the packaged Robot 3: train one for this config "
        "(`robot3 ik train --out ik_weights.json`) and name it in hlc.ik.weights")
    doc = json.loads(SHIPPED.read_text())
    doc["legs"]["R3"]["trained_for"]["link_lengths_m"][2] = 0.18  # as if trained for a shorter tibia
    stale = tmp_path / "stale.json"
    stale.write_text(json.dumps(doc))
    code = main(["sim", "--scenario", "stand", "--speed", "max", "--duration", "1",
                 "--set", "hlc.ik.runtime=network", "--set", f"hlc.ik.weights={stale}"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.endswith(f"{stale}: leg R3 was trained for the link lengths (coxa, femur, tibia) "
                        "[0.1, 0.16, 0.18] m, the config's are [0.1, 0.16, 0.19] m; "
                        f"retrain it (`robot3 ik train --out {stale}`)")
    del doc["legs"]["R3"]["trained_for"]  # a file from before the record: refused too
    stale.write_text(json.dumps(doc))
    with pytest.raises(NetworkFileError, match="leg R3 does not say which leg model"):
        NetworkBodyIK.for_robot(CFG.robot, str(stale), KIN.joint_index, Q0)


def test_the_tracker_runtime_never_reads_the_network_file(monkeypatch: pytest.MonkeyPatch) -> None:
    def no(*_: object, **__: object) -> None:
        raise AssertionError("the tracker runtime read the IK network file")

    monkeypatch.setattr(network, "load", no)
    monkeypatch.setattr(network_ik, "load", no)
    for sets in ([], _narrowed_l1(), ["hlc.ik.weights=/nonexistent/w.json"]):  # stale, missing: no matter
        cfg = load_config(None, sets)
        ctl = HlcController(cfg, StandBehaviour(reference_footholds(KIN), 0.20, 0.0))
        assert isinstance(ctl.ik, BodyIK)


def test_a_relative_weights_path_is_taken_from_its_config_files_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    here = tmp_path / "cwd"
    here.mkdir()
    monkeypatch.chdir(here)
    (tmp_path / "robot" / "nets").mkdir(parents=True)
    (tmp_path / "robot" / "nets" / "w.json").write_bytes(SHIPPED.read_bytes())
    path = tmp_path / "robot" / "my.toml"
    text = packaged_config_text()
    assert 'weights = "robot3_ik.json"' in text
    path.write_text(text.replace('weights = "robot3_ik.json"', 'weights = "nets/w.json"'))
    cfg = load_config(path)
    assert cfg.hlc.ik.weights == str(tmp_path / "robot" / "nets" / "w.json")
    NetworkBodyIK.for_robot(cfg.robot, cfg.hlc.ik.weights, KIN.joint_index, Q0)  # found and current
    # given with --set: from the working directory, as a user typing it means
    assert load_config(path, ["hlc.ik.weights=w2.json"]).hlc.ik.weights == str(here / "w2.json")
    assert load_config(None, ["hlc.ik={weights = 'a/w3.json'}"]).hlc.ik.weights == str(here / "a" / "w3.json")
    assert load_config(path, ["hlc.ik.weights=/abs/w.json"]).hlc.ik.weights == "/abs/w.json"
    assert load_config(path, ["hlc.ik.weights="]).hlc.ik.weights == ""  # none
    # a config given by a relative path: still its own folder
    monkeypatch.chdir(tmp_path)
    assert load_config("robot/my.toml").hlc.ik.weights == str(tmp_path / "robot" / "nets" / "w.json")


def test_a_copy_of_the_packaged_config_is_told_where_the_shipped_network_is(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "robot3.toml"
    path.write_text(packaged_config_text())  # copied to edit it: robot3_ik.json is not beside it
    assert main(["ik", "eval", "--config", str(path), "--json"]) == 2
    err = capsys.readouterr().err
    assert f"IK network file {tmp_path / network.SHIPPED}: not found" in err
    assert f"the network for the packaged Robot 3 is {SHIPPED}: copy it beside the config" in err


def test_train_without_out_never_overwrites_the_shipped_network(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert ik_cmd.default_out(CFG) == Path(ik_cmd.DEFAULT_WEIGHTS)  # the packaged config's: ./ik_weights.json
    assert ik_cmd.default_out(load_config(None, ["hlc.ik.weights=mine.json"])) == tmp_path / "mine.json"
    assert ik_cmd.default_out(load_config(None, ["hlc.ik.weights="])) == Path(ik_cmd.DEFAULT_WEIGHTS)


def test_the_table_cache_is_in_the_users_cache_folder_or_nowhere(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "c"))
    legs = leg_models(CFG.robot)
    one = ik_cmd.table_cache({"L1": legs["L1"]}, "heldout", 15.0, 0.25)
    assert one is not None and one.parent == tmp_path / "c" / "robot3" / "ik"
    narrowed = leg_models(load_config(None, _narrowed_l1()).robot)
    assert ik_cmd.table_cache({"L1": narrowed["L1"]}, "heldout", 15.0, 0.25) != one  # another leg model
    assert ik_cmd.table_cache({"L1": legs["L1"]}, "heldout", 15.0, 0.0) != one  # another grid
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "file"))  # cannot hold a folder: no cache
    assert ik_cmd.cache_dir() is None
    assert ik_cmd.table_cache({"L1": legs["L1"]}, "heldout", 15.0, 0.25) is None
