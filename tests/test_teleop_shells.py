"""The teleop shells' own parts: `--teleop` on `robot3 sim` (real-time speed only) and `robot3
hlc` (scenario teleop, no other), the HLC's sources (the live server accepting /cmd_vel started
before any sink asks for the server, the keyboard on a pipe), and the sim's forwarding of its
terminal's keys (cbreak while it runs, restored after)."""

from __future__ import annotations

import io
import os
import pty
import subprocess
import sys
import termios
import time
from types import SimpleNamespace
from typing import Any

import pytest

from config import load_config
from hlc.posture_scenarios import TeleopScenario, build_posture_scenario, scenario_overrides
from mcaplog import live
from tools.cli import main
from tools.hlc_cmd import _keys_on_stdin, scenario_name, teleop_sources
from tools.sim_cmd import KeyForwarder


@pytest.mark.parametrize("argv", [
    ["sim", "--teleop", "--speed", "max"],
    ["sim", "--scenario", "teleop", "--speed", "4"],
    ["sim", "--teleop", "--scenario", "walk"],
    ["hlc", "--teleop", "--scenario", "turn", "--port", "loop://"],
])
def test_teleop_is_refused_where_it_cannot_be(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "teleop" in err and len(err.strip().splitlines()) == 1


def test_the_scenario_name() -> None:
    assert scenario_name(None, False) == "valve-sweep"
    assert scenario_name(None, True) == scenario_name("teleop", True) == "teleop"
    assert scenario_name("teleop", False) == "teleop"
    assert scenario_name("walk", False) == "walk"


def _scenario() -> TeleopScenario:
    scenario = build_posture_scenario("teleop", load_config(None, list(scenario_overrides("teleop"))))
    assert isinstance(scenario, TeleopScenario)
    return scenario


def test_the_hlc_s_sources_serve_cmd_vel_to_the_log_s_sink_and_read_keys_from_a_pipe(
        monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("foxglove")
    scenario = _scenario()
    read_fd, write_fd = os.pipe()
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(os.fdopen(read_fd, "rb")))
    monkeypatch.setattr(live, "_shared", None)
    try:
        with teleop_sources(scenario, scenario.cfg, 0) as summary:
            server = live.live_server(0)  # what a LiveSink asks for: the server with /cmd_vel
            assert [t.topic for t in server.client_topics] == ["/cmd_vel"]
            os.write(write_fd, b"wa")
            deadline = time.monotonic() + 3.0
            while summary()["accepted"] < 2:
                assert time.monotonic() < deadline, summary()
                time.sleep(0.01)
            latest = scenario.teleop.latest()
            assert latest is not None and latest.source == "keyboard"
            assert (latest.command.vx, latest.command.yaw_rate) == (0.01, 0.05)
        s = summary()
        assert s["keyboard_keys"] == 2 and s["client_publish"]["channels"] == 0 and s["bad_messages"] == 0
    finally:
        os.close(write_fd)
        live.stop_live_server()


def test_keys_are_read_from_a_terminal_or_a_pipe_only(monkeypatch: pytest.MonkeyPatch, tmp_path: Any) -> None:
    with open(os.devnull) as devnull:
        monkeypatch.setattr(sys, "stdin", devnull)
        assert not _keys_on_stdin()  # systemd's stdin
    path = tmp_path / "keys"
    path.write_text("w")
    with path.open() as file:
        monkeypatch.setattr(sys, "stdin", file)
        assert not _keys_on_stdin()  # a file is not someone typing
    controller, terminal = pty.openpty()
    try:
        monkeypatch.setattr(sys, "stdin", os.fdopen(terminal, "r", closefd=False))
        assert _keys_on_stdin()
    finally:
        os.close(controller)
        os.close(terminal)


def test_the_sim_forwards_its_terminal_s_keys_and_restores_it(monkeypatch: pytest.MonkeyPatch) -> None:
    controller, terminal = pty.openpty()
    child = subprocess.Popen([sys.executable, "-c", "import sys; print(sys.stdin.buffer.read(3))"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        monkeypatch.setattr(sys, "stdin", os.fdopen(terminal, "r", closefd=False))
        before = termios.tcgetattr(terminal)
        keys = KeyForwarder()
        assert keys.stdin == subprocess.PIPE
        keys.start(child)  # type: ignore[arg-type]
        assert not termios.tcgetattr(terminal)[3] & termios.ICANON  # keys as pressed
        assert termios.tcgetattr(terminal)[3] & termios.ISIG  # Ctrl-C still stops the run
        os.write(controller, b"w\x1b")
        deadline = time.monotonic() + 3.0
        while keys.forwarded < 2:
            assert time.monotonic() < deadline
            keys.pump()
            time.sleep(0.01)
        os.write(controller, b"[")
        while keys.forwarded < 3:
            assert time.monotonic() < deadline
            keys.pump()
            time.sleep(0.01)
        keys.close()
        assert termios.tcgetattr(terminal) == before
        out, _ = child.communicate(timeout=10)
        assert out.strip() == "b'w\\x1b['"
    finally:
        if child.poll() is None:
            child.kill()
        os.close(controller)
        os.close(terminal)


def test_without_a_terminal_the_sim_forwards_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    with open(os.devnull) as devnull:
        monkeypatch.setattr(sys, "stdin", devnull)
        keys = KeyForwarder()
        assert keys.stdin == subprocess.DEVNULL
        keys.start(SimpleNamespace(stdin=None))  # type: ignore[arg-type]
        keys.pump()
        keys.close()
        assert keys.forwarded == 0
