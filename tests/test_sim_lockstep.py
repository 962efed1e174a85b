"""`robot3 sim --speed max`: LLC, HLC, emulated line and plant in lockstep (timeline/lockstep.py)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from config import load_config
from config.dutyfile import DutyRow
from hlc.scenarios import OpenLoopScenario, ValveSweepScenario
from llc.frames import FrameRecord
from protocol import catalog as cat
from protocol.wire import link_codec
from timeline.lockstep import run_lockstep, summary
from tools.cli import main


class Masks:
    def __init__(self) -> None:
        self.frames: list[list[int]] = []

    def __call__(self, frame: FrameRecord) -> None:
        self.frames.append(list(frame.valve_mask))


def test_a_lockstep_run_is_reproducible_to_the_byte() -> None:
    cfg = load_config(None, ["llc.hal=rig"])
    runs = []
    for _ in range(2):
        masks = Masks()
        result = run_lockstep(cfg, ValveSweepScenario(cfg), 1.0, consume=masks)
        s = summary(result)
        s.pop("wall_seconds")
        s.pop("realtime_factor")
        runs.append((s, masks.frames))
    assert runs[0] == runs[1]
    s = runs[0][0]
    assert s["sensor_frames_received"] == s["sensor_frames_sent"] == 80
    assert s["llc_handshakes"] == s["hlc_handshakes"] == 1 and s["watchdog_trips"] == 0
    assert s["transactions_ok"] == 1  # the ENABLE of every joint


def test_duties_commanded_by_the_hlc_reach_the_valves_exactly() -> None:
    cfg = load_config(None, ["llc.hal=null"])
    masks = Masks()
    scenario = OpenLoopScenario(cfg, [DutyRow(0, (37,) * cfg.robot.valves)])
    result = run_lockstep(cfg, scenario, 1.0, consume=masks)
    assert result.valves_safe_at_end
    late = [m for frame in masks.frames[-40:] for m in frame]  # long after the handshake
    for valve in range(cfg.robot.valves):
        energized = sum(m >> valve & 1 for m in late)
        assert abs(energized - 40 * 37) <= 37, (valve, energized)  # 37 % of every period
    first = [m for m in masks.frames[0]]
    assert not any(first)  # nothing moves before the session opens and the ENABLE is done


def test_an_authenticated_link_runs_and_costs_16_bytes_a_frame(tmp_path: Path) -> None:
    key = tmp_path / "link.key"
    key.write_bytes(b"a shared secret of some length\n")
    plain_cfg = load_config(None, ["llc.hal=null"])
    auth_cfg = load_config(None, ["llc.hal=null", f"link.auth_key_file={json.dumps(str(key))}"])
    plain = summary(run_lockstep(plain_cfg, ValveSweepScenario(plain_cfg), 1.0, consume=Masks()))
    auth = summary(run_lockstep(auth_cfg, ValveSweepScenario(auth_cfg), 1.0, consume=Masks()))
    assert auth["sensor_frames_received"] == auth["sensor_frames_sent"] == 80
    assert auth["watchdog_trips"] == 0 and auth["transactions_ok"] == 1
    assert auth["uplink_bytes"] - plain["uplink_bytes"] >= 80 * 16


def test_a_peer_with_another_key_is_never_heard(tmp_path: Path) -> None:
    cfg = load_config()
    mine, theirs = tmp_path / "a.key", tmp_path / "b.key"
    mine.write_bytes(b"0123456789abcdef")
    theirs.write_bytes(b"fedcba9876543210")
    llc = link_codec(replace(cfg.link, auth_key_file=str(mine)), cat.ROLE_LLC)
    hlc = link_codec(replace(cfg.link, auth_key_file=str(theirs)), cat.ROLE_HLC).receiver()
    plain = link_codec(cfg.link, cat.ROLE_HLC).receiver()
    wire = llc.encode(cat.Heartbeat(period=1, state=cat.STATE_WAITING), 0)
    assert hlc.feed_messages(wire) == [] and hlc.counters()["unauthenticated"] == 1
    assert plain.feed_messages(wire) == [] and plain.counters()["payload_errors"] == 1


def test_an_unusable_key_file_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    short = tmp_path / "short.key"
    short.write_bytes(b"tiny")
    assert main(["sim", "--speed", "max", "--duration", "0.1", "--set",
                 f"link.auth_key_file={json.dumps(str(short))}"]) == 2
    assert "short.key" in capsys.readouterr().err
