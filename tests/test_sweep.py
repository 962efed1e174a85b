"""`robot3 sweep`: specs refused before any run, naming the key; a run's seed deriving every
seed; failed runs as rows; --resume; Ctrl-C keeping the rows; and the same runs.csv from the
in-process engine and a 2-worker local Dask cluster. The runs are tiny (0.1 - 0.3 s simulated)."""

from __future__ import annotations

import csv
import functools
import json
from pathlib import Path

import pytest

from config import load_config
from tools.cli import main
from tools.errors import UsageError
from tools.sweep_spec import derived_seed, parse_spec, plan_runs, read_spec, seed_keys, with_seeds
from tools.sweep_table import TIMING

ROOT = Path(__file__).resolve().parent.parent
TINY = 'scenario = "stand"\nduration_s = 0.1\nseeds = 1\n'


def spec_file(tmp_path: Path, text: str, name: str = "spec.toml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize(("text", "named"), [
    (TINY + "sedes = 3\n", "sedes: unknown key"),
    (TINY + '[grid]\n"sim.valve_variabilty" = [0.1]\n', "grid.sim.valve_variabilty = 0.1: unknown key"),
    (TINY + '[grid]\n"sim.valve_variability" = [0.2, 1.5]\n', "grid.sim.valve_variability = 1.5"),
    (TINY + '[grid]\n"sim.valve_variability" = []\n',
     "grid.sim.valve_variability: expected a non-empty list"),
    (TINY + '[set]\nllc.pulse_scheme = "pwn"\n', "set.llc.pulse_scheme = \"pwn\""),
    (TINY + '[grid]\ncalibrate = [false, 1]\n', "grid.calibrate: values must be true or false"),
    (TINY + 'calibrate = true\n[grid]\ncalibrate = [false, true]\n', "calibrate: given both"),
    (TINY + '[grid]\n"sim.pneumatics.seed" = [1, 2]\n', "grid.sim.pneumatics.seed: seeds are derived"),
    (TINY + 'plot_figure = "travel_m"\n', "plot_figure: 'travel_m' is not a figure of stand"),
    ('scenario = "valve-sweep"\nduration_s = 1\nseeds = 1\n', "scenario: 'valve-sweep' has no figures"),
    ('scenario = "teleop"\nduration_s = 1\nseeds = 1\n', "scenario: 'teleop' has no figures to sweep"),
    ('scenario = "walk"\nseeds = 1\n', "duration_s: missing required key"),
    (TINY + '[set]\n"llc.hal" = "null"\n', "llc.hal: 'null': a sweep judges the simulated plant"),
])
def test_a_bad_spec_is_refused_before_any_run_naming_the_key(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, named: str) -> None:
    out = tmp_path / "out"
    assert main(["sweep", spec_file(tmp_path, text), "--out", str(out), "--scheduler", "sync"]) == 2
    err = capsys.readouterr().err
    assert named in err and err.count("\n") == 1, err
    assert not (out / "runs.csv").exists()


def test_a_grid_point_the_config_refuses_as_a_whole_is_named() -> None:
    # each value passes alone; together the plant refuses them (suspended with a payload)
    spec = parse_spec(TINY + '[grid]\n"sim.suspended" = [true]\n"sim.payload_kg" = [0.0, 5.0]\n', "s.toml")
    with pytest.raises(UsageError, match=r"grid point sim.suspended=true, sim.payload_kg=5.0 \(sim\): susp"):
        plan_runs(spec, None, [])


def test_a_run_seed_derives_every_seed_of_the_schema() -> None:
    keys = seed_keys()
    assert {"sim.seed", "sim.pneumatics.seed", "sim.sensors.seed", "rig.seed"} <= set(keys)
    cfg = with_seeds(load_config(None), 2)
    got = {k: functools.reduce(getattr, k.split("."), cfg) for k in keys}
    assert got == {k: derived_seed(2, k) for k in keys}
    assert len(set(got.values())) == len(keys)  # one stream per key, none shared
    assert all(0 <= v < 2**63 for v in got.values())
    assert derived_seed(3, "sim.seed") != derived_seed(2, "sim.seed")


def test_the_shipped_example_is_package_data_and_plans_24_runs() -> None:
    shipped = (ROOT / "examples" / "sweeps" / "valve_spread.toml").read_text()
    assert (ROOT / "tools" / "sweeps" / "valve_spread.toml").read_text() == shipped
    spec = read_spec("valve_spread")  # the packaged one, by name
    assert spec == parse_spec(shipped, spec.source)
    tasks = plan_runs(spec, None, [])
    assert len(tasks) == 24 and spec.duration_s == 20.0
    assert spec.swept == ("sim.valve_variability", "calibrate")
    assert sorted({t.cfg.sim.valve_variability for t in tasks}) == [0.0, 0.2, 0.4, 0.6]
    assert sum(t.calibrate for t in tasks) == 12


def test_a_failed_run_is_a_row_with_its_error_and_resume_runs_only_what_is_missing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    grid = '[grid]\n"llc.valve_curves" = ["", "/nonexistent/curves.json"]\n'
    args = ["sweep", spec_file(tmp_path, TINY + grid), "--out", str(out), "--scheduler", "sync", "--json"]
    assert main(args) == 1  # a run failed: exit 1, its row says why
    first = json.loads(capsys.readouterr().out)
    assert (first["runs"], first["ran"], first["failed"]) == (2, 2, 1)
    ok, bad = rows(out / "runs.csv")
    assert ok["error"] == "" and ok["fell"] in ("true", "false") and ok["success"] in ("true", "false")
    assert bad["error"].startswith("ValveCurveError: /nonexistent/curves.json") and bad["fell"] == ""
    assert (out / "summary.png").stat().st_size > 0
    point = rows(out / "summary.csv")
    assert [(p["runs"], p["failed"]) for p in point] == [("1", "0"), ("0", "1")]

    assert main(args) == 2  # the same DIR again without --resume: refused, nothing lost
    assert "--resume" in capsys.readouterr().err and len(rows(out / "runs.csv")) == 2
    two_seeds = spec_file(tmp_path, TINY.replace("seeds = 1", "seeds = 2") + grid)
    assert main(["sweep", two_seeds, "--out", str(out), "--scheduler", "sync", "--json", "--resume"]) == 1
    again = json.loads(capsys.readouterr().out)
    # the finished run is kept (its row as it was), the failed one runs again, seed 1 is new
    assert (again["runs"], again["ran"], again["skipped"], again["failed"]) == (4, 3, 1, 2)
    now = rows(out / "runs.csv")
    assert [r["run"] for r in now] == ['llc.valve_curves="",seed=0', 'llc.valve_curves="",seed=1',
                                       'llc.valve_curves="/nonexistent/curves.json",seed=0',
                                       'llc.valve_curves="/nonexistent/curves.json",seed=1']
    assert now[0] == ok
    other = spec_file(tmp_path, TINY.replace("0.1", "0.2") + grid, "other.toml")
    assert main(["sweep", other, "--out", str(out), "--scheduler", "sync", "--resume"]) == 2
    assert "duration_s" in capsys.readouterr().err  # another duration: not the same sweep


def test_ctrl_c_keeps_the_finished_rows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from tools import sweep_engine
    from tools.sweep_run import RunResult

    calls: list[str] = []

    def run_one(task):  # type: ignore[no-untyped-def]
        calls.append(task.key)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return RunResult(task.key, {"fell": False, "success": True, "height_end_m": 0.2}, wall_s=0.1)

    monkeypatch.setattr(sweep_engine, "run_one", run_one)
    out = tmp_path / "out"
    spec = spec_file(tmp_path, TINY.replace("seeds = 1", "seeds = 3"))
    assert main(["sweep", spec, "--out", str(out), "--scheduler", "sync"]) == 130
    assert "interrupted" in capsys.readouterr().err
    kept = rows(out / "runs.csv")
    assert [r["run"] for r in kept] == ["seed=0"] and kept[0]["success"] == "true"
    assert rows(out / "summary.csv")[0]["runs"] == "1" and (out / "summary.png").exists()


def test_the_same_runs_in_this_process_and_on_a_two_worker_local_cluster(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A run's figures depend on its config and seed only, not on the worker or how many."""
    spec = spec_file(tmp_path, 'scenario = "stand"\nduration_s = 0.3\nseeds = 1\n'
                               '[grid]\n"sim.valve_variability" = [0.0, 0.4]\n')
    workers = {}
    for engine in ("sync", "local"):
        extra = ["--workers", "2"] if engine == "local" else []
        assert main(["sweep", spec, "--out", str(tmp_path / engine), "--scheduler", engine, "--json",
                     *extra]) == 0
        workers[engine] = json.loads(capsys.readouterr().out)["workers"]
    assert workers == {"sync": 1, "local": 2}
    here, there = (rows(tmp_path / e / "runs.csv") for e in ("sync", "local"))
    assert len(here) == 2 and all(not r["error"] for r in here + there)
    assert all(r["worker"].startswith("tcp://") for r in there)  # the cluster's workers ran them
    for row in here + there:
        for key in TIMING:
            del row[key]
    assert here == there
    assert here[0]["max_abs_roll_deg"] != here[1]["max_abs_roll_deg"]  # the valve spread did something


def test_a_sweep_refused_before_its_first_row_leaves_its_dir_reusable(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    spec = spec_file(tmp_path, TINY + '[set]\n"llc.valve_curves" = "/nonexistent/curves.json"\n')
    assert main(["sweep", spec, "--out", str(out), "--scheduler", "no-such-engine"]) == 2
    assert "--scheduler 'no-such-engine'" in capsys.readouterr().err
    assert main(["sweep", spec, "--out", str(out), "--scheduler", "sync"]) == 1  # no --resume needed
    assert [r["error"][:15] for r in rows(out / "runs.csv")] == ["ValveCurveError"]
