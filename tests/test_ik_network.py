"""hlc.ik.tables / hlc.ik.network / `robot3 ik`: the section 5.7 network. Tiny grids."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from config import load_config
from hlc.ik import network, tables
from hlc.ik.network import IKNetwork, NetworkFileError
from hlc.ik.strain_energy import leg_models, mmp
from tools.cli import main

CFG = load_config()
LEGS = leg_models(CFG.robot)


@pytest.fixture(autouse=True)
def own_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """`robot3 ik` caches its tables in the user's cache folder: the tests use one of their own."""
    folder = tmp_path_factory.mktemp("cache")
    monkeypatch.setenv("XDG_CACHE_HOME", str(folder))
    return folder


def _small_box(leg_name: str, half: tuple[float, float, float] = (0.04, 0.04, 0.02)) -> tables.WorkspaceBox:
    c = tables.standing_foot(LEGS[leg_name])
    return tables.WorkspaceBox((float(c[0]), float(c[1]), float(c[2])), half)


@pytest.fixture(scope="module")
def small_table() -> tables.IKTable:
    return tables.build_table(LEGS["L1"], 0.02, box=_small_box("L1"))


@pytest.fixture(scope="module")
def trained(small_table: tables.IKTable) -> network.TrainResult:
    return network.train(small_table, iterations=40, starts=2, start_iterations=5, seed=3)


def _random_net(leg: str = "L1", seed: int = 0) -> IKNetwork:
    rng = np.random.default_rng(seed)
    n = LEGS[leg].n
    return IKNetwork(leg, LEGS[leg].kinds, rng.normal(0, 1, (3 * n, 4)), rng.normal(0, 1, (n, 3 * n)),
                     np.array([0.2, 0.18, -0.2]), np.array([0.14, 0.14, 0.07]),
                     LEGS[leg].q_mr, (LEGS[leg].upper - LEGS[leg].lower) / 2)


def test_table_points_are_minimum_strain_energy_solutions_in_range(small_table: tables.IKTable) -> None:
    t = small_table
    assert t.grid_points == 5 * 5 * 3 and len(t.p) + t.out_of_range + t.unreachable == t.grid_points
    assert len(t.p) > 40
    leg = LEGS["L1"]
    assert np.all(t.q >= leg.lower - 1e-12) and np.all(t.q <= leg.upper + 1e-12)
    for i in (0, len(t.p) // 2, len(t.p) - 1):  # continuation = MMP from q_mr (the primary locus)
        assert np.linalg.norm(leg.fk(t.q[i]) - t.p[i]) < 1e-6
        assert np.max(np.abs(mmp(leg, t.p[i]).q - t.q[i])) < 1e-6


def test_table_cache_round_trips(small_table: tables.IKTable, tmp_path: Path) -> None:
    path = tmp_path / "t.npz"
    tables.save([small_table], path)
    back = tables.load(path)["L1"]
    assert np.array_equal(back.q, small_table.q) and np.array_equal(back.p, small_table.p)
    assert back.kinds == small_table.kinds and back.out_of_range == small_table.out_of_range


def test_network_file_round_trips(tmp_path: Path) -> None:
    nets = {"L1": _random_net("L1"), "L2": _random_net("L2", 1)}
    path = tmp_path / "w.json"
    network.save(nets, path, {"note": "x"})
    back = network.load(path, {"L1": LEGS["L1"].kinds, "L2": LEGS["L2"].kinds})
    p = np.array([[0.21, 0.17, -0.19], [0.25, 0.2, -0.22]])
    for leg in nets:
        assert np.array_equal(back[leg].forward(p), nets[leg].forward(p))
        assert back[leg].kinds == nets[leg].kinds and back[leg].joint_range is None
    ranged = {"L1": replace(nets["L1"], joint_range=(tuple(LEGS["L1"].lower), tuple(LEGS["L1"].upper)))}
    network.save(ranged, path)
    assert network.load(path)["L1"].joint_range == ranged["L1"].joint_range
    assert network.load(path)["L1"].mirrored("R1").joint_range == ranged["L1"].joint_range


@pytest.mark.parametrize(("mutate", "words"), [
    (lambda d: d.update(format="other"), "not a robot3-ik-network"),
    (lambda d: d.update(version=99), "version 99"),
    (lambda d: d["legs"]["L1"].update(w_in=[[1.0, 2.0]]), "'w_in' has shape"),
    (lambda d: d["legs"]["L1"].update(w_out="abc"), "'w_out'"),
    (lambda d: d["legs"]["L1"].pop("in_half_m"), "missing 'in_half_m'"),
    (lambda d: d["legs"]["L1"].update(in_half_m=[0.1, 0.0, 0.1]), "'in_half_m' must be > 0"),
    (lambda d: d["legs"]["L1"]["w_in"][0].__setitem__(0, float("nan")), "non-finite"),
    (lambda d: d["legs"]["L1"].update(lower_rad=[0.0] * 5), "missing 'upper_rad'"),
    (lambda d: d["legs"]["L1"].update(lower_rad=[0.0] * 4, upper_rad=[1.0] * 5), "'lower_rad' has shape"),
    (lambda d: d["legs"]["L1"].update(trained_for=[1.0]), "'trained_for' must be an object"),
    (lambda d: d["legs"]["L1"].update(trained_for={"link_lengths_m": "x"}),
     "'trained_for.link_lengths_m' must be a non-empty list of numbers"),
])
def test_bad_network_files_are_refused_with_clear_errors(tmp_path: Path, mutate: object, words: str) -> None:
    path = tmp_path / "w.json"
    network.save({"L1": _random_net()}, path)
    doc = json.loads(path.read_text())
    mutate(doc)  # type: ignore[operator]
    path.write_text(json.dumps(doc))
    with pytest.raises(NetworkFileError, match=str(path).replace("\\", "\\\\")) as exc:
        network.load(path)
    assert words in str(exc.value)


def test_missing_leg_wrong_joints_and_non_json_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "w.json"
    network.save({"L1": _random_net()}, path)
    with pytest.raises(NetworkFileError, match="no network for leg L2"):
        network.load(path, {"L1": LEGS["L1"].kinds, "L2": LEGS["L2"].kinds})
    with pytest.raises(NetworkFileError, match="leg L1 has joints"):
        network.load(path, {"L1": LEGS["L2"].kinds})
    path.write_text("{not json")
    with pytest.raises(NetworkFileError, match="not JSON"):
        network.load(path)
    with pytest.raises(NetworkFileError, match="not found"):
        network.load(tmp_path / "none.json")


def test_a_network_is_stamped_only_for_the_leg_and_range_it_was_trained_for(
        trained: network.TrainResult, tmp_path: Path) -> None:
    net = trained.net  # L1's, on a table of the config's joint range
    assert net.trained_for is None and net.mirrored("R1").trained_for is None
    stamped = network.stamped(net, LEGS["L1"])
    assert stamped.trained_for == network.leg_record(LEGS["L1"])
    assert network.stamped(net.mirrored("R1"), LEGS["R1"]).trained_for == network.leg_record(LEGS["R1"])
    path = tmp_path / "w.json"
    network.save({"L1": stamped}, path)
    assert network.load(path)["L1"].trained_for == stamped.trained_for  # round-trips exactly
    network.check_trained_for(path, network.load(path), LEGS)  # the legs it has: L1, current
    # a quantity that follows from the range and geometry is named when they do not differ (the
    # code computing it changed); one the file does not have, too
    assert stamped.trained_for is not None
    moved = replace(stamped, trained_for={**stamped.trained_for, "foot_at_midrange_m": (0.1, 0.2, -0.2)})
    with pytest.raises(NetworkFileError, match=r"leg L1 was trained for the foot position at the "
                                               r"midrange posture \[0.1, 0.2, -0.2\] m, the config's are"):
        network.check_trained_for(path, {"L1": moved}, LEGS)
    short = replace(stamped, trained_for={k: v for k, v in stamped.trained_for.items() if k != "shoulder_m"})
    with pytest.raises(NetworkFileError, match=r"leg L1 was trained for no shoulder position \(x, y\) "
                                               r"\(the file does not say\)"):
        network.check_trained_for(path, {"L1": short}, LEGS)
    with pytest.raises(ValueError, match="the network is leg L1's"):
        network.stamped(net, LEGS["R1"])
    assert net.joint_range is not None
    other = replace(net, joint_range=(net.joint_range[0], tuple(v + 0.1 for v in net.joint_range[1])))
    with pytest.raises(ValueError, match="joint range"):
        network.stamped(other, LEGS["L1"])


def test_analytic_pseudoinverse_equals_finite_differences() -> None:
    net = _random_net()
    rng = np.random.default_rng(5)
    for _ in range(5):
        p = np.array([0.2, 0.18, -0.2]) + rng.uniform(-0.1, 0.1, 3)
        h = 1e-6
        fd = np.stack([(net.forward(p + e) - net.forward(p - e)) / (2 * h) for e in np.eye(3) * h], axis=1)
        assert np.allclose(net.pinv(p), fd, rtol=1e-6, atol=1e-6)
    batch = np.array([0.2, 0.18, -0.2]) + rng.uniform(-0.1, 0.1, (4, 3))
    assert np.allclose(net.pinv(batch)[2], net.pinv(batch[2]))
    assert np.allclose(net.velocity(batch[1], [1.0, 0, 0]), net.pinv(batch[1])[:, 0])


def test_mirrored_network_mirrors_the_foot() -> None:
    net = _random_net("L1")
    r = net.mirrored("R1")
    p = np.array([0.22, 0.18, -0.2])
    assert np.allclose(r.forward(p * [1, -1, 1]), net.forward(p))


def test_training_reduces_the_error_and_jjstar_is_near_identity(small_table: tables.IKTable,
                                                                trained: network.TrainResult) -> None:
    assert trained.rms_end < trained.rms_start
    leg, net = LEGS["L1"], trained.net
    start = network.train(small_table, iterations=1, starts=1, start_iterations=1, seed=3,
                          robust_rounds=0).net
    def med(n: IKNetwork) -> float:
        q = n.forward(small_table.p)
        e = [np.linalg.norm(leg.fk(a) - b) for a, b in zip(q, small_table.p, strict=True)]
        return float(np.median(e))
    assert med(net) < med(start)
    assert med(net) < 2e-3  # 2 mm on the small box after a short run
    for i in (len(small_table.p) // 3, len(small_table.p) // 2):
        p = small_table.p[i]
        jj = leg.jacobian(net.forward(p)) @ net.pinv(p)
        assert np.linalg.norm(jj - np.eye(3), ord=2) < 0.5  # the seed: ~0.3 (Eq. 59)


def test_ik_train_and_eval_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                               monkeypatch: pytest.MonkeyPatch, own_cache: Path) -> None:
    # a tiny workspace so the whole command runs in seconds
    monkeypatch.setattr(tables, "HALF_XY_M", 0.03)
    monkeypatch.setattr(tables, "HALF_Z_M", 0.015)
    out = tmp_path / "w.json"
    assert main(["ik", "train", "--out", str(out), "--joint-weight", "0"]) == 2
    assert "--joint-weight must be in (0, 100]" in capsys.readouterr().err and not out.exists()
    assert main(["ik", "train", "--out", str(out), "--starts", "2", "--polish", "3"]) == 2
    assert "--polish must be 1..--starts (2)" in capsys.readouterr().err and not out.exists()
    assert main(["ik", "train", "--out", str(out), "--spacing-mm", "15", "--iterations", "5",
                 "--starts", "4", "--polish", "2", "--legs", "L1,R1", "--joint-weight", "0.5", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["out"] == str(out) and s["legs"]["R1"] == {"mirrored_from": "L1"}
    # the tables are cached in the user's cache folder, never beside the weights
    assert Path(s["tables_cache"]).parent == own_cache / "robot3" / "ik" and Path(s["tables_cache"]).exists()
    assert not list(tmp_path.glob("*.npz"))
    for leg in ("L1", "R1"):  # each leg stamped with the leg model it was trained for, its own
        assert network.load(out)[leg].trained_for == network.leg_record(LEGS[leg])
    meta = json.loads(out.read_text())["meta"]
    assert (meta["joint_weight"], meta["starts"], meta["polish"]) == (0.5, 4, 2)
    assert set(network.load(out)) == {"L1", "R1"}
    assert main(["ik", "eval", "--weights", str(out), "--json"]) == 0
    e = json.loads(capsys.readouterr().out)
    for key in ("median_error_mm", "max_error_mm", "circle_max_z_error_mm", "square_max_z_error_mm",
                "jjstar_minus_i_median", "jjstar_minus_i_max", "posture_deviation_deg_median",
                "posture_deviation_deg_p95"):
        assert isinstance(e[key], float) and np.isfinite(e[key])
    assert 0.0 <= e["posture_deviation_deg_median"] <= e["posture_deviation_deg_p95"]
    assert e["held_out_points"] > 0 and set(e["legs"]) == {"L1", "R1"}
    assert Path(e["tables_cache"]).parent == own_cache / "robot3" / "ik" and not list(tmp_path.glob("*.npz"))
    # config key names the weights
    assert main(["ik", "eval", "--set", f"hlc.ik.weights={out}", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["median_error_mm"] == e["median_error_mm"]
    assert main(["ik", "eval", "--weights", str(out)]) == 0  # for a person: the totals, then each leg
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"IK network {out}: held-out foot error median")
    assert [ln.split(":")[0].strip() for ln in lines[-2:]] == ["L1", "R1"]


def test_ik_eval_refuses_missing_and_bad_weights(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["ik", "eval", "--set", "hlc.ik.weights=", "--json"]) == 2  # (the packaged config has one)
    assert "hlc.ik.weights" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "robot3-ik-network", "version": 7}')
    assert main(["ik", "eval", "--weights", str(bad)]) == 2
    assert "version 7" in capsys.readouterr().err


def test_the_reweighted_rounds_lower_the_median_foot_error_on_a_dense_table() -> None:
    leg = LEGS["L3"]
    table = tables.build_table(leg, 0.006, box=_small_box("L3"))  # 1,372 points for 63 weights
    assert len(table.p) >= network.ROBUST_POINTS_PER_WEIGHT * 63

    def median_error(n: IKNetwork) -> float:
        q = n.forward(table.p)
        return float(np.median([np.linalg.norm(leg.fk(a) - b) for a, b in zip(q, table.p, strict=True)]))

    plain = network.train(table, iterations=40, starts=2, start_iterations=5, seed=3, robust_rounds=0).net
    robust = network.train(table, iterations=40, starts=2, start_iterations=5, seed=3).net
    assert median_error(robust) < 0.5 * median_error(plain)  # measured: 0.05 against 0.16 mm


def test_the_true_foot_rows_are_the_derivative_of_the_true_foot_error(small_table: tables.IKTable) -> None:
    leg = LEGS["L1"]
    rng = np.random.default_rng(5)
    c_in, h_in, c_out, h_out = network._scales(small_table)
    x = np.hstack([(small_table.p - c_in) / h_in, np.ones((len(small_table.p), 1))])
    yt = (small_table.q - c_out) / h_out
    fit = network._Fit(x, yt, None, 0.3, leg.batch, small_table.p, c_out, h_out,
                       weights=rng.uniform(0.5, 2.0, len(x)))
    w_in, w_out = rng.normal(0, 1, (15, 4)), rng.normal(0, 0.3, (5, 15))
    r, a = fit.evaluate(w_in, w_out, rows=True)
    assert a is not None and r.shape == (len(x), 3 + 5) and a.shape == (len(x), 8, 5)
    s = network.sig(x @ w_in.T)
    for j, hh in ((0, 2), (3, 9), (4, 14)):  # W_O[j, h] moves y_j by eps * s_h at every point
        eps = 1e-6
        up, down = w_out.copy(), w_out.copy()
        up[j, hh] += eps
        down[j, hh] -= eps
        numeric = (fit.evaluate(w_in, up, rows=False)[0]
                   - fit.evaluate(w_in, down, rows=False)[0]) / (2 * eps)
        np.testing.assert_allclose(numeric, a[:, :, j] * s[:, hh][:, None], rtol=1e-5, atol=1e-6)
    # the foot rows are the true foot error in mm, the joint rows the scaled joint error
    feet, _ = leg.batch(c_out + h_out * (s @ w_out.T))
    plain = fit.unweighted().evaluate(w_in, w_out, rows=False)[0]
    np.testing.assert_allclose(plain[:, :3], 1e3 * (feet - small_table.p), rtol=1e-12)
    np.testing.assert_allclose(plain[:, 3:], 0.3 * (s @ w_out.T - yt), rtol=1e-12)


def test_training_on_the_true_foot_error_lowers_it_for_a_redundant_leg(small_table: tables.IKTable) -> None:
    leg = LEGS["L1"]

    def median_error_mm(n: IKNetwork) -> float:
        feet, _ = leg.batch(n.forward(small_table.p))
        return float(np.median(np.linalg.norm(feet - small_table.p, axis=1)) * 1e3)

    linearised = network.train(small_table, iterations=40, starts=2, start_iterations=5, seed=3,
                               robust_rounds=0).net
    true = network.train(small_table, iterations=40, starts=2, start_iterations=5, seed=3, robust_rounds=0,
                         kinematics=leg.batch, true_iterations=20).net
    assert median_error_mm(true) < 0.97 * median_error_mm(linearised)  # measured: 0.085 against 0.093 mm


def _training_median_mm(leg_name: str, net: IKNetwork, table: tables.IKTable) -> float:
    feet, _ = LEGS[leg_name].batch(net.forward(table.p))
    return float(np.median(np.linalg.norm(feet - table.p, axis=1)) * 1e3)


def test_polishing_several_scouted_starts_keeps_the_one_with_the_least_median_error() -> None:
    leg = LEGS["L3"]
    table = tables.build_table(leg, 0.006, box=_small_box("L3"))
    common = {"iterations": 30, "starts": 6, "start_iterations": 8, "start_points": 300,
              "start_true_iterations": 4, "seed": 4, "robust_rounds": 2, "robust_iterations": 10,
              "kinematics": leg.batch, "true_iterations": 10}
    one = network.train(table, polish=1, **common).net  # type: ignore[arg-type]
    three = network.train(table, polish=3, **common).net  # type: ignore[arg-type]
    # the first polished start is polish=1's own (deterministic), so three can only be as good or better
    medians = [_training_median_mm("L3", n, table) for n in (one, three)]
    assert medians[1] <= medians[0]
    assert not np.array_equal(one.w_in, three.w_in)  # measured: the second start won, 0.096 against 0.102 mm
    with pytest.raises(ValueError, match="starts and polish"):
        network.train(table, polish=0)


def test_the_median_rounds_lower_the_median_foot_error() -> None:
    leg = LEGS["L3"]
    table = tables.build_table(leg, 0.006, box=_small_box("L3"))
    common = {"iterations": 40, "starts": 2, "start_iterations": 5, "seed": 3, "kinematics": leg.batch,
              "true_iterations": 10, "robust_rounds": 3, "robust_iterations": 20}
    l1 = network.train(table, **common).net  # type: ignore[arg-type]
    sharper = network.train(table, median_rounds=3, **common).net  # type: ignore[arg-type]
    # measured: 0.059 against 0.070 mm
    assert _training_median_mm("L3", sharper, table) < 0.95 * _training_median_mm("L3", l1, table)


def test_legs_trained_side_by_side_get_the_weights_of_a_one_process_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tables, "HALF_XY_M", 0.03)
    monkeypatch.setattr(tables, "HALF_Z_M", 0.015)
    files = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"w{jobs}.json"
        assert main(["ik", "train", "--out", str(out), "--spacing-mm", "15", "--iterations", "5",
                     "--starts", "3", "--polish", "2", "--legs", "L1,L3", "--jobs", jobs, "--json"]) == 0
        assert set(json.loads(capsys.readouterr().out)["legs"]) == {"L1", "L3"}
        files[jobs] = network.load(out)
    for leg in ("L1", "L3"):
        assert np.array_equal(files["1"][leg].w_in, files["2"][leg].w_in)
        assert np.array_equal(files["1"][leg].w_out, files["2"][leg].w_out)
    assert main(["ik", "train", "--out", str(tmp_path / "x.json"), "--jobs", "0"]) == 2
    assert "--jobs must be 1..64" in capsys.readouterr().err
