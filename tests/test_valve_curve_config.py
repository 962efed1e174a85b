"""`llc.valve_curves`: the LLC's law runs on the curve file the config points at, the active
set is attached to the LLC's log, and the replay runs on the attached set."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from config import load_config
from llc.control.commanded import CommandedLaw
from llc.control.valve_curve import ATTACHMENT_NAME, TableCurve, ValveCurves, eq20
from mcaplog.reader import read_attachment
from tests.test_replay import _TwoJointsInPosition
from timeline.lockstep import run_lockstep
from tools.cli import main


def _curves_file(path: Path) -> Path:
    """Tables for the valves of L2.ctf and R1.ctf: Eq. (20) shifted 10 % of duty later (the
    plant's 80 Hz valves open about that much later than the seed's 50 Hz ones)."""
    curves = ValveCurves(48)
    grid = [float(d) for d in range(0, 101, 5)]
    for valve in (24, 25, 2, 3):
        curves.set_table(valve, grid, [max(0.0, eq20(d - 10.0)) for d in grid])
    curves.save(path)
    return path


def test_the_law_uses_the_configured_tables_and_eq21_elsewhere(tmp_path: Path) -> None:
    path = _curves_file(tmp_path / "curves.json")
    law = CommandedLaw.from_config(load_config(None, [f"llc.valve_curves={path}"]))
    curves = law.spring.curves
    assert isinstance(curves.curve(24), TableCurve)
    assert curves.curve(24).force(50.0) == pytest.approx(eq20(40.0))  # the file's shifted table
    assert curves.curve(0).force(50.0) == pytest.approx(eq20(50.0), abs=0.01)  # saved as Eq. (20)
    assert not CommandedLaw.from_config(load_config()).spring.curves.tables()  # default: Eq. (21)


@pytest.mark.parametrize("content, says", [(None, "cannot read"), ("{", "not valid JSON"),
                                            ('{"version": 1, "valves": [{"valve": 99}]}', "valve")])
def test_a_bad_curve_file_is_one_clear_config_error(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    content: str | None, says: str) -> None:
    path = tmp_path / "curves.json"
    if content is not None:
        path.write_text(content)
    code = main(["sim", "--speed", "max", "--duration", "0.1", "--set", f"llc.valve_curves={path}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert str(path) in err[0] and says in err[0] and "Traceback" not in err[0]


def test_the_active_curves_are_attached_and_the_replay_runs_on_them(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _curves_file(tmp_path / "curves.json")
    cfg = load_config(None, ["sim.suspended=true", f"llc.valve_curves={path}"])
    run = tmp_path / "run"
    run_lockstep(cfg, _TwoJointsInPosition(cfg), 1.0, consume=lambda f: None, log_dir=run)
    data = read_attachment([run / "llc.mcap"], ATTACHMENT_NAME)
    assert data is not None
    assert json.loads(data) == ValveCurves.load(path).to_json()
    path.unlink()  # the replay must not need the file: the log carries the set
    capsys.readouterr()
    assert main(["replay", str(run), "--into", "llc", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    for check in ("link", "duties"):
        assert report[check]["ticks_differing"] == 0 and report[check]["duty_frames_differing"] == 0
    # and the curves mattered: the same run on Eq. (21) commands other duties
    plain = tmp_path / "plain"
    run_lockstep(load_config(None, ["sim.suspended=true"]), _TwoJointsInPosition(cfg), 1.0,
                 consume=lambda f: None, log_dir=plain)
    assert read_attachment([plain / "llc.mcap"], ATTACHMENT_NAME) is None
    assert (run / "llc.mcap").read_bytes() != (plain / "llc.mcap").read_bytes()
