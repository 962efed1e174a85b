"""Bad input from outside: each gets one clear error line and a non-zero exit, or a
counted drop, never a traceback and never a driven valve.

- a corrupted config file (not TOML, an unknown key, a wrong type, a value out of range):
  `robot3 llc` exits 2 with one line naming the file and the key;
- an HLC built for another robot (another config hash) or another protocol version, and a
  peer without the link key: the LLC refuses or drops every frame, counted, and no session
  ever drives a valve;
- random bytes on the LLC's port: counted and discarded; the LLC keeps ticking with every valve
  safe (its own log shows no valve bit set, ever).
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from mcaplog import topics as T
from mcaplog.reader import iter_run, scan_file
from protocol import catalog as cat
from protocol.catalog import PROTOCOL_VERSION
from protocol.cobs import encode as cobs_encode
from protocol.codec import SCHEMA_BYTES, frame_crc, payload_of
from tests.marks import WALL_CLOCK_DAEMONS
from tools.cli import main

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize(("text", "sets", "fragment"), [
    ("[llc\ntick_hz = 8000\n", [], "robot3.toml"),  # not TOML
    ("[llc]\ntick_rate = 8000\n", [], "llc.tick_rate"),  # an unknown key
    ("[llc]\ntick_hz = \"fast\"\n", [], "llc.tick_hz"),  # a wrong type
    ("[llc]\ntick_hz = 100\n", [], "tick_hz must be 250..50000"),  # out of range
    ("[robot]\n", [], "at least one joint"),  # a file without the robot
    (None, ["link.auth_key_file=/nonexistent/key"], "/nonexistent/key"),  # a key file that is not there
    (None, ["llc.overrun_limit=2"], "overrun_limit must be 0..1"),
])
def test_a_corrupted_config_is_one_line_and_exit_2(tmp_path: Path, text: str | None, sets: list[str],
                                                  fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["llc", "--hal", "null", "--port", "loop://", "--duration", "0.2"]
    if text is not None:
        cfg = tmp_path / "robot3.toml"
        cfg.write_text(text)
        argv += ["--config", str(cfg)]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0] and "Traceback" not in err[0], err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    rows = Path("/proc/net/tcp").read_text().splitlines()[1:]
    return any(f":{port:04X} " in r and r.split()[3] == "0A" for r in rows)


def _llc(port: int, run: Path, seconds: float, *sets: str) -> subprocess.Popen[str]:
    args = [sys.executable, "-m", "tools.cli", "llc", "--hal", "null", "--port",
            f"tcp-listen://127.0.0.1:{port}", "--log", str(run), "--duration", str(seconds), "--json"]
    for s in sets:
        args += ["--set", s]
    proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    while not _listening(port):
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < end
        time.sleep(0.05)
    return proc


def _hlc(port: int, seconds: float, *sets: str) -> dict[str, object]:
    args = [sys.executable, "-m", "tools.cli", "hlc", "--port", f"socket://127.0.0.1:{port}",
            "--scenario", "valve-sweep", "--duration", str(seconds), "--json"]
    for s in sets:
        args += ["--set", s]
    done = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    return json.loads(done.stdout)  # type: ignore[no-any-return]


def _until_logged(run: Path, done: Callable[[list[str]], bool], timeout_s: float = 60.0) -> None:
    """Until the decode results the LLC logged of the frames it received (/llc/link, read from
    its file as it is written) satisfy `done`: the LLC has read and decoded what was sent."""
    path = run / "llc.mcap"
    end = time.monotonic() + timeout_s
    results: list[str] = []
    while time.monotonic() < end:
        if path.exists():
            _scan, msgs = scan_file(path)
            results = [f["result"] for m in msgs if m.topic == "/llc/link"
                       if (f := T.decode(T.BY_NAME["/llc/link"], m.data))["direction"] == 0]
            if done(results):
                return
        time.sleep(0.1)
    raise AssertionError(f"the LLC's log did not show what was sent within {timeout_s:g} s: {results[-20:]}")


def _summary_of(llc: subprocess.Popen[str]) -> dict[str, Any]:
    """The LLC's JSON summary once it has stopped (at its --duration, or on SIGTERM), having
    exited cleanly without a traceback."""
    out, err = llc.communicate(timeout=60)
    assert llc.returncode == 0 and "Traceback" not in err, err
    return json.loads(out)  # type: ignore[no-any-return]


def _never_driven(run: Path) -> None:
    masks = [m for msg in iter_run(run, topics=["/llc/ticks"])
             for m in T.decode(T.BY_NAME["/llc/ticks"], msg.data)["valve_mask"]]
    assert masks and not any(masks), "a valve was driven"


@WALL_CLOCK_DAEMONS
def test_peers_the_llc_must_not_obey_are_refused_or_dropped_and_counted(tmp_path: Path) -> None:
    key, wrong = tmp_path / "k", tmp_path / "w"
    key.write_bytes(os.urandom(24).hex().encode())
    wrong.write_bytes(os.urandom(24).hex().encode())
    port, run = _free_port(), tmp_path / "run"
    llc = _llc(port, run, 600.0, f"link.auth_key_file={key}")  # stopped by SIGTERM
    try:
        other_robot = _hlc(port, 1.5, f"link.auth_key_file={key}", "llc.pwm_hz=50")  # another config hash
        no_key = _hlc(port, 1.5)  # plain frames to an authenticated LLC
        wrong_key = _hlc(port, 1.5, f"link.auth_key_file={wrong}")
        llc.send_signal(signal.SIGTERM)  # a clean stop
        s = _summary_of(llc)
    finally:
        if llc.poll() is None:
            llc.kill()
    assert s["handshakes"] == 0 and s["valves_safe_at_end"]
    assert s["link"]["hello_refused"] >= 1  # the other robot's HELLO, refused with the reason
    assert s["decoder"]["unauthenticated"] > 0  # the keyless and the wrong-key peers' frames
    assert all(h["handshakes"] == 0 for h in (other_robot, no_key, wrong_key))
    _never_driven(run)


@WALL_CLOCK_DAEMONS
def test_random_bytes_and_another_protocol_version_on_the_port_are_counted_and_drive_nothing(
        tmp_path: Path) -> None:
    port, run = _free_port(), tmp_path / "run"
    llc = _llc(port, run, 600.0)  # stopped by SIGTERM once it has read every byte
    rng = random.Random(7)
    try:
        with socket.create_connection(("127.0.0.1", port)) as peer:
            for _ in range(50):  # 100 kB of noise, in bursts
                peer.sendall(bytes(rng.randrange(256) for _ in range(2000)))
                time.sleep(0.01)
            # well-formed frames of another protocol version (COBS and CRC right), and of another
            # schema (the CRC continues over the schema hash, so theirs fails ours)
            payload = payload_of(cat.Heartbeat(period=1, state=0))
            peer.sendall(b"\x00")  # end the noise's last partial frame
            other_version = ((PROTOCOL_VERSION + 1) % 4, SCHEMA_BYTES)
            other_schema = (PROTOCOL_VERSION, b"\x01\x02\x03\x04")
            for version, schema in (other_version, other_schema):
                body = bytes((version << 6 | cat.Heartbeat.TYPE_ID, 0, 0)) + payload
                crc = frame_crc(body, schema)
                for _ in range(5):
                    peer.sendall(cobs_encode(body + bytes((crc >> 8, crc & 0xFF))) + b"\x00")
            # open until the LLC has decoded it all: the other version's five frames, then the
            # other schema's five (rejected by their CRC). Closed earlier, with the LLC's own
            # frames unread here, the close is a reset, which discards what it had not yet read
            _until_logged(run, lambda r: r.count("version") >= 5 and len(r) - r.index("version") >= 10)
        llc.send_signal(signal.SIGTERM)
        s = _summary_of(llc)
    finally:
        if llc.poll() is None:
            llc.kill()
    d = s["decoder"]
    rejected = sum(d[k] for k in ("crc_failures", "cobs_errors", "too_short", "too_long", "payload_errors",
                                  "version_mismatches", "unknown_types"))
    assert rejected > 10 and d["bytes_discarded"] > 0 and d["frames_good"] == 0
    assert d["version_mismatches"] >= 5  # the other version's frames, each counted
    assert s["handshakes"] == 0 and s["valves_safe_at_end"]
    _never_driven(run)
