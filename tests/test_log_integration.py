"""Logs of whole runs: lockstep and two-process simulations, and a kill -9 of the LLC."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from mcaplog import topics as T
from mcaplog.reader import iter_run, scan_file
from tests.conftest import RealTimeRun
from tests.marks import WALL_CLOCK_DAEMONS
from tools.cli import main


def decoded(run: Path, topic: str) -> list[dict]:  # type: ignore[type-arg]
    t = T.BY_NAME[topic]
    return [T.decode(t, m.data) for m in iter_run(run, topics=[topic])]


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("lockstep") / "run"
    assert main(["sim", "--speed", "max", "--duration", "1", "--log", str(run), "--json",
                 "--scenario", "valve-sweep"]) == 0
    return run


def test_a_lockstep_run_logs_every_tick_every_frame_and_the_truth(lockstep_run: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("llc", "hlc", "sim"):
        scan, _ = scan_file(lockstep_run / f"{name}.mcap")
        assert scan.complete and not scan.error
        assert set(scan.metadata) == {"robot3.run", "robot3.config", "robot3.clock"}
        assert scan.metadata["robot3.clock"]["source"] == "simulated"
    ticks = decoded(lockstep_run, "/llc/ticks")
    assert [t["first_tick"] for t in ticks] == [100 * i for i in range(80)]
    assert all(len(t["valve_mask"]) == 100 and len(t["adc_raw"]) == 42 for t in ticks)
    joints = decoded(lockstep_run, "/llc/joints")
    assert len(joints) == 80 and all(len(j["angle"]) == 24 for j in joints)
    assert {d for j in joints for d in j["duty_extensor"]} - set(range(101)) <= {255}
    assert any(j["mode"] == [1] * 24 for j in joints)  # the sweep enables every joint
    assert len(decoded(lockstep_run, "/sim/body")) == 100  # 100 Hz from tick 0
    sent = [f for f in decoded(lockstep_run, "/hlc/link") if f["direction"] == 1]
    got = [f for f in decoded(lockstep_run, "/llc/link") if f["direction"] == 0]
    assert [f["raw"] for f in got] == [f["raw"] for f in sent][: len(got)]  # a clean line: same bytes
    assert all(f["result"] == "ok" for f in got)
    commands = Counter(c["message"] for c in decoded(lockstep_run, "/hlc/commands"))
    assert commands["DutyCycles"] > 70 and commands["Hello"] >= 1
    # one clock: a tick's log time is the run's start plus its simulated time
    t0 = int(scan_file(lockstep_run / "llc.mcap")[0].metadata["robot3.clock"]["time0_ns"])
    first = next(iter_run(lockstep_run, topics=["/llc/ticks"]))
    assert first.log_time_ns == t0 and abs(t0 - time.time_ns()) < 3600e9
    capsys.readouterr()
    assert main(["log", "check", str(lockstep_run), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["ticks"]["gaps"] == 0 and report["ticks"]["frames"] == 80


def test_lockstep_logs_are_deterministic(lockstep_run: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    assert main(["sim", "--speed", "max", "--duration", "1", "--log", str(again), "--json",
                 "--scenario", "valve-sweep"]) == 0
    for topic in ("/llc/ticks", "/llc/joints", "/sim/joints", "/hlc/link"):
        a = [m.data for m in iter_run(lockstep_run, topics=[topic])]
        b = [m.data for m in iter_run(again, topics=[topic])]
        assert a == b, topic


def test_a_run_directory_is_never_overwritten(lockstep_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--speed", "max", "--duration", "0.1", "--log", str(lockstep_run)]) == 2
    assert "already holds" in capsys.readouterr().err


@WALL_CLOCK_DAEMONS
def test_two_processes_each_write_their_file(realtime_stand: RealTimeRun, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    run = realtime_stand.log
    zero = set()
    for name in ("llc", "hlc", "sim"):
        scan, _ = scan_file(run / f"{name}.mcap")
        assert scan.complete, name
        assert scan.metadata["robot3.clock"]["source"] == "realtime"
        if name != "hlc":  # the HLC's own clock starts on its own
            zero.add(scan.metadata["robot3.clock"]["time0_ns"])
    assert len(zero) == 1 and "0" not in zero  # the plant process logs on the LLC's tick 0
    assert main(["log", "check", str(run), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ticks"]["gaps"] == 0 and report["ticks"]["frames"] >= 220
    events = [e["message"] for e in decoded(run, "/llc/events")]
    assert events[0].startswith("llc started") and "valves safe" in events[-1]
    # two processes on one machine share the wall clock: the measured offset must find ~0
    assert main(["log", "merge", str(run), "--out", str(tmp_path / "all.mcap"), "--json"]) == 0
    clock = json.loads(capsys.readouterr().out)["clock"]
    assert clock["source"] == "link frames" and clock["matched_frames"] > 100
    lo, hi = clock["offset_bounds_ns"]
    # the true offset (0) within the measured bounds; how tight they are depends on the load on
    # the machine (2.2 ms off-centre was seen in CI with pytest busy on both CPUs), so only a
    # sanity bound on their width
    assert lo <= 0 <= hi and lo <= clock["offset_ns"] <= hi and hi - lo < 50_000_000


def _wait_for_ticks(path: Path, frames: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            _scan, msgs = scan_file(path)
            if sum(1 for m in msgs if m.topic == "/llc/ticks") >= frames:
                return
        time.sleep(0.1)
    raise AssertionError(f"{path}: fewer than {frames} frames after {timeout_s} s")


def _last_tick_time(path: Path) -> int:
    _scan, msgs = scan_file(path)
    return max(m.log_time_ns for m in msgs if m.topic == "/llc/ticks")


@WALL_CLOCK_DAEMONS
@pytest.mark.parametrize("group", [False, True])
def test_kill_9_of_the_llc_loses_at_most_250_ms(tmp_path: Path, group: bool) -> None:
    """kill -9 of the LLC alone: its writer finishes the file; of the LLC and its writer
    together (the whole process group): the file is cut, and reads up to its last chunk."""
    run = tmp_path / "k"
    cmd = [sys.executable, "-m", "tools.cli", "llc", "--port", "loop://", "--log", str(run)]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for_ticks(run / "llc.mcap", 80)  # a second of ticks is on disk
        killed_at = time.time_ns()
        if group:
            writers = subprocess.run(["pgrep", "-f", f"mcaplog.writer_proc {run}"], capture_output=True,
                                     text=True).stdout.split()
            for pid in writers:
                os.kill(int(pid), signal.SIGKILL)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    if not group:  # the writer sees end-of-file and finishes
        deadline = time.monotonic() + 60
        while not scan_file(run / "llc.mcap")[0].complete and time.monotonic() < deadline:
            time.sleep(0.05)
        assert scan_file(run / "llc.mcap")[0].complete
    else:
        assert not scan_file(run / "llc.mcap")[0].complete
    lost_ns = killed_at - _last_tick_time(run / "llc.mcap")
    assert lost_ns <= 250_000_000 + 12_500_000  # + the frame in progress when it died


def test_mcap_ros2_reads_the_written_files_as_we_logged_them(lockstep_run: Path) -> None:
    """An independent decoder (mcap_ros2, from the files' own ros2msg schemas) against ours."""
    from mcap_ros2.reader import read_ros2_messages

    for name in ("llc", "sim"):
        ours = [(m.topic, m.log_time_ns, T.decode(T.BY_NAME[m.topic], m.data))
                for m in iter_run(lockstep_run / f"{name}.mcap")
                if T.BY_NAME[m.topic].message is not None]
        cdr = [t.name for t in T.topics_of(name) if t.message is not None]  # type: ignore[arg-type]
        theirs = list(read_ros2_messages(str(lockstep_run / f"{name}.mcap"), topics=cdr))
        assert len(theirs) == len(ours) > 0
        for (topic, t, mine), msg in zip(ours, theirs, strict=True):
            assert (msg.channel.topic, msg.log_time_ns) == (topic, t)
            for field, value in mine.items():
                got = getattr(msg.ros_msg, field)
                if isinstance(value, list):
                    got = list(got)
                    if value and isinstance(value[0], float):
                        # NaN: a per-joint law value the law did not have (/llc/joints)
                        assert got == pytest.approx(value, rel=1e-6, nan_ok=True), (topic, field)
                    else:
                        assert [type(v)(g) for g, v in zip(got, value, strict=True)] == value, (topic, field)
                else:
                    assert got == pytest.approx(value), (topic, field)
