"""systemd's notify protocol (`deploy.sdnotify`): the datagrams on a real AF_UNIX socket standing
in for systemd, the watchdog withheld when progress stops, failures counted not raised, and
`robot3 llc` / `robot3 hlc` under it: READY, WATCHDOG pings, STOPPING on SIGTERM."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from deploy.sdnotify import LivenessPinger, SystemdNotifier
from tests.marks import WALL_CLOCK_DAEMONS


@pytest.fixture
def systemd(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(5.0)
    try:
        yield path, sock
    finally:
        sock.close()


def received(sock: socket.socket, until: str, timeout: float = 20.0) -> list[str]:
    """Every datagram up to and including the first containing `until`."""
    got: list[str] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            got.append(sock.recv(4096).decode())
        except TimeoutError:
            continue
        if until in got[-1]:
            return got
    raise AssertionError(f"no {until!r} in {got}")


def test_without_notify_socket_everything_is_a_no_op() -> None:
    n = SystemdNotifier({})
    assert not n.enabled and n.watchdog_interval_s is None
    assert not n.ready("x") and not n.watchdog() and n.sent == 0 and n.failed == 0
    pinger = LivenessPinger(n, lambda: 1)
    pinger.poll()
    assert pinger.pings == 0


def test_the_datagrams(systemd: tuple[str, socket.socket]) -> None:
    path, sock = systemd
    n = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "3000000"})
    assert n.enabled and n.watchdog_interval_s == 1.5
    assert n.ready("ticking")
    assert sock.recv(4096).decode() == f"READY=1\nSTATUS=ticking\nMAINPID={os.getpid()}"
    n.status("two\nlines")
    assert sock.recv(4096) == b"STATUS=two lines"  # one field per line: a newline cannot split it
    n.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    n.stopping("bye")
    assert sock.recv(4096) == b"STOPPING=1\nSTATUS=bye"
    assert n.sent == 4 and n.failed == 0


def test_an_abstract_socket_and_a_watchdog_meant_for_another_pid() -> None:
    name = f"robot3-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(5.0)
    try:
        n = SystemdNotifier({"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
        assert n.enabled and n.watchdog_interval_s is None  # the watchdog is for pid 1, not us
        n.ready()
        assert sock.recv(4096).startswith(b"READY=1")
    finally:
        sock.close()


def test_a_gone_supervisor_is_counted_not_raised(tmp_path: Path) -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "nobody")})
    assert not n.ready() and not n.watchdog()
    assert n.failed == 2 and n.sent == 0 and n.last_error
    assert n.summary()["failed"] == 2


def test_the_watchdog_pings_only_while_progress_moves(systemd: tuple[str, socket.socket]) -> None:
    path, sock = systemd
    n = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"})  # ping every 0.1 s
    now = [100.0]
    done = [0]
    pinger = LivenessPinger(n, lambda: done[0], clock=lambda: now[0])
    for step in range(10):  # 1 s of polls every 10 ms with progress
        done[0] += 1
        now[0] += 0.01 if step else 0.0
        pinger.poll()
    assert pinger.pings == 1  # the first poll, then not before 0.1 s has passed
    for _ in range(30):  # 0.3 s more with progress: three more intervals
        now[0] += 0.01
        done[0] += 1
        pinger.poll()
    assert pinger.pings == 4
    for _ in range(50):  # progress stops: one more ping (it moved since the last), then none
        now[0] += 0.01
        pinger.poll()
    assert pinger.pings == 5 and pinger.withheld == 4
    done[0] += 1
    now[0] += 0.1
    pinger.poll()
    assert pinger.pings == 6  # and resume when it moves again
    assert all(sock.recv(4096) == b"WATCHDOG=1" for _ in range(6))


def _daemon(args: list[str], path: str) -> subprocess.Popen[bytes]:
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"}
    return subprocess.Popen([sys.executable, "-m", "tools.cli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


@WALL_CLOCK_DAEMONS
@pytest.mark.parametrize("args", [["llc", "--hal", "null", "--port", "loop://", "--json"],
                                  ["hlc", "--port", "loop://", "--json"]], ids=["llc", "hlc"])
def test_a_daemon_under_systemd_says_ready_pings_and_says_stopping_on_sigterm(
        systemd: tuple[str, socket.socket], args: list[str]) -> None:
    path, sock = systemd
    proc = _daemon(args, path)
    try:
        first = received(sock, "READY=1")
        assert "MAINPID=" in first[-1] and "STATUS=" in first[-1]
        pings = received(sock, "WATCHDOG=1")
        assert pings[-1] == "WATCHDOG=1"
        received(sock, "WATCHDOG=1")  # and again: 0.2 s apart while it runs
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    stops = received(sock, "STATUS=stopped")
    assert any(s.startswith("STOPPING=1") for s in stops)
    import json

    summary = json.loads(out)
    assert summary["systemd"]["enabled"] and summary["systemd"]["watchdog_pings"] >= 2
    assert summary["systemd"]["failed"] == 0
    if args[0] == "llc":
        assert summary["valves_safe_at_end"] and summary["interrupted"]
