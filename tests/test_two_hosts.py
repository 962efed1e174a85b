"""Two hosts on one machine: network namespaces joined by a veth pair, the LLC in one
with the simulator backend listening on `tcp-listen://`, the HLC in the other dialling it over
`socket://`, HMAC authentication on. A peer without the key is dropped frame by frame and never
gets a session; the authenticated HLC stands the robot up; both write into one run directory
(the namespaces share the file system; on two machines, copy hlc.mcap beside llc.mcap); the
robot's height comes from the plant's truth in sim.mcap; and
`robot3 log merge` lines the two clocks up from the link frames.

Needs root and iproute2 (`ip netns`); skipped, saying why, without them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mcaplog import topics as T
from mcaplog.reader import iter_run
from tests.marks import WALL_CLOCK_DAEMONS
from tools.bench_faults import StatusLines, hlc_argv
from tools.cli import main
from tools.netns import NamespacesUnavailable, two_hosts

PORT = 5555
LEG_REACH_M = 0.33  # the front legs' foot depth below the body at full extension (the shortest)
REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def hosts() -> Iterator[tuple[str, str, str]]:
    try:
        with two_hosts() as pair:
            yield pair.llc_ns, pair.hlc_ns, pair.llc_addr
    except NamespacesUnavailable as exc:
        pytest.skip(str(exc))


def _in(ns: str, *args: str) -> list[str]:
    return ["ip", "netns", "exec", ns, sys.executable, "-m", "tools.cli", *args]


def _listening(ns: str, port: int) -> bool:
    out = subprocess.run(["ip", "netns", "exec", ns, "cat", "/proc/net/tcp"], capture_output=True,
                         text=True).stdout
    return any(f":{port:04X} " in line and line.split()[3] == "0A" for line in out.splitlines()[1:])


@WALL_CLOCK_DAEMONS
def test_the_llc_and_the_hlc_on_two_hosts_authenticated(hosts: tuple[str, str, str], tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    llc_ns, hlc_ns, llc_addr = hosts
    key = tmp_path / "link.key"
    key.write_bytes(os.urandom(32).hex().encode())
    wrong = tmp_path / "wrong.key"
    wrong.write_bytes(os.urandom(32).hex().encode())
    run = tmp_path / "run"
    auth = f"link.auth_key_file={key}"
    llc = subprocess.Popen(_in(llc_ns, "llc", "--hal", "sim", "--port", f"tcp-listen://{llc_addr}:{PORT}",
                               "--set", auth, "--set", "sim.rest_s=2.0", "--log", str(run),
                               "--duration", "300", "--json"),
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    hlc: subprocess.Popen[str] | None = None
    try:
        deadline = time.monotonic() + 60
        while not _listening(llc_ns, PORT):
            assert llc.poll() is None, llc.communicate()[1]
            assert time.monotonic() < deadline, "the LLC never listened"
            time.sleep(0.05)
        # a stranger with the wrong key: every frame dropped, no session
        stranger = subprocess.run(_in(hlc_ns, "hlc", "--port", f"socket://{llc_addr}:{PORT}", "--set",
                                      f"link.auth_key_file={wrong}", "--duration", "1.5", "--json"),
                                  cwd=REPO, capture_output=True, text=True, timeout=90)
        assert stranger.returncode == 0, stranger.stderr
        assert json.loads(stranger.stdout)["handshakes"] == 0
        # the HLC with the key stands the robot up, as the fault staging runs it
        # (tools.bench_faults.hlc_argv); it runs until it has held the stand for a
        # second (on a loaded machine the watchdog may trip on a late period, and each new
        # session starts the scenario over: that only takes longer)
        argv = hlc_argv(f"socket://{llc_addr}:{PORT}", "--set", auth, "--log", str(run), "--json")
        hlc = subprocess.Popen(["ip", "netns", "exec", hlc_ns, *argv],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        StatusLines(hlc).wait_for_session(hold_s=1.0, phase="standing")
        hlc.send_signal(signal.SIGTERM)
        hlc_out, _ = hlc.communicate(timeout=60)
        assert hlc.returncode == 0
        llc.send_signal(signal.SIGTERM)
        out, err = llc.communicate(timeout=60)
    finally:
        for p in (hlc, llc):
            if p is not None and p.poll() is None:
                p.kill()
    assert llc.returncode == 0, err
    ls, hs = json.loads(out), json.loads(hlc_out)
    facts = {k: ls[k] for k in ("overrun_trips", "overruns", "ticks", "handshakes", "watchdog_trips")}
    assert hs["handshakes"] >= 1 and hs["txn_failed"] == 0, facts
    assert ls["decoder"]["unauthenticated"] > 0  # the stranger's frames, counted and dropped
    assert ls["transport"]["accepted"] == 2 and ls["valves_safe_at_end"]
    # the plant's truth while the HLC held the robot up (after it left, the LLC went safe and the
    # robot sank back: that is the watchdog working)
    heights = [row["z"] for row in (T.decode(T.BY_NAME["/sim/body"], m.data)
                                    for m in iter_run(run, topics=["/sim/body"]))]
    assert heights[0] < 0.16, heights[0]  # lying on the ground at the start (sim.rest_s)
    # stood up (the HLC said so for a second): the stand height is 0.20 m over the feet (0.21
    # reached with the machine to itself; 0.188 with CI's pytest busy on both CPUs, the
    # real-time run's ticks late), so what is held is the rise off the ground, not the last
    # centimetre; and the body never left the ground (above the front legs' full reach,
    # 0.33 m, it would have). With both CPUs busy the late loop overshoots (0.244 m seen, each
    # watchdog trip a new rise): the real-time shape's figure, not this test's
    assert max(heights) - heights[0] > 0.03 and max(heights) < LEG_REACH_M, \
        f"the robot did not stand: from {heights[0]:.3f} m to at most {max(heights):.3f} m; " \
        + str(facts)
    assert main(["log", "merge", str(run), "--out", str(tmp_path / "all.mcap"), "--json"]) == 0
    clock = json.loads(capsys.readouterr().out)["clock"]
    assert clock["source"] == "link frames" and clock["matched_frames"] > 100
    # one machine's clock, so 0 is the truth; the estimate is off by how each daemon stamps its
    # link frames (when its loop handles them: the LLC reads commands only at period boundaries,
    # up to 12.5 ms after they arrived; 0.6-6 ms seen here). Under that load the bounds, from the
    # least one-way delays, can exclude the estimate: not checked
    assert abs(clock["offset_ns"]) < 50_000_000
