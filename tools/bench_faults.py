"""`robot3 bench faults`: the designed faults (a killed HLC, a noisy line, a stalled tick ...),
staged on this machine and measured from the LLC's own log (`tests/test_faults.py` runs the
same functions and holds them to what a loaded machine meets; this bench prints the figures).

Each fault comes once the HLC (`stand`, `--status`) has commanded the robot for FAULT_AFTER_S
without a break (`StatusLines`), and each run ends once the LLC's log shows a valve driven again
after it (`wait_driven_after`): conditions with a generous deadline, not sleeps, so a slow
start-up or a flapping session on a loaded machine only takes longer:
- kill -9 of the HLC mid-stand: the LLC (sim backend, `tcp-listen://` on loopback) and an HLC;
  the HLC is killed; HLC_ABSENT_S later a new HLC connects to the same LLC.
- a cut link: the HLC dials through a relay (`CuttableProxy`) that the bench cuts for CUT_S and
  restores; the HLC (`tcp://`, redialling) is never restarted.
- a cut serial line: the relay process between two ptys (`python -m protocol.relay
  --cut-on-signal`) carries nothing for CUT_S from the signal; neither daemon restarted.
- a noisy line: the stand scenario's posture loop in lockstep over the emulated line with a
  byte error rate (`--seconds`, default 12 s at 1e-3; the issue's 10 minutes at 1e-4 is
  `robot3 sim --scenario walk --speed max --duration 600 --byte-error-rate 1e-4 --log DIR`).

The figure of the first three: from the last good command the LLC received (/llc/link) to the
first tick from which every valve bit stays clear (/llc/ticks), target <= 50 ms; and whether a
session drove the valves again after the fault. Wall-clock runs on a noisy machine: one figure
per run.
"""

from __future__ import annotations

import itertools
import json
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from mcaplog import topics as T
from mcaplog.reader import iter_run
from protocol import catalog as cat
from tools.hlc_cmd import STATUS_PREFIX

REPO = Path(__file__).resolve().parent.parent
SAFE_TARGET_MS = 50.0
# The staging: the fault comes once the HLC has commanded the robot for FAULT_AFTER_S (standing
# up); a cut lasts CUT_S, a killed HLC is absent HLC_ABSENT_S; after it, the run ends once the
# LLC's log shows a valve driven again (`wait_driven_after`).
# Every HLC the staging starts runs the packaged config, the exact tracker IK included: its
# controller step is about 0.3 ms of each 12.5 ms period here (`robot3 bench hlc`), below the
# IK network's 0.56 ms. (The staging ran the network while the tracker cost 7 ms a period, more
# than an HLC gets beside a CPU hog on a loaded machine.) HLC_SETS: what the staging would set.
HLC_SETS: tuple[str, ...] = ()
# A second of commands drives the valves (the stand's rise); a silence of 0.5 s is ten watchdog
# timeouts (4 periods, 50 ms) and more than twice the 0.2 s gap `safe_after_last_command` looks
# for, so a watchdog that failed to fire would leave the valves driven ten times too long.
FAULT_AFTER_S = 1.0
SESSION_TIMEOUT_S = 90.0  # a generous deadline: on a loaded machine a start-up alone took > 4 s
CUT_S = 0.5
HLC_ABSENT_S = 0.5
POLL_S = 0.25  # how often the staging reads the LLC's log for a driven valve


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "tools.cli", *args]


def wait_listening(port: int, proc: subprocess.Popen[str], timeout: float = 20.0) -> None:
    """Until something listens on 127.0.0.1:`port` (read from /proc/net/tcp: no probe
    connection that the LLC would count as a peer)."""
    end = time.monotonic() + timeout
    hexport = f":{port:04X} "
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"the LLC exited: {proc.communicate()[1].strip()}")
        rows = Path("/proc/net/tcp").read_text().splitlines()[1:]
        if any(hexport in line and line.split()[3] == "0A" for line in rows):
            return
        time.sleep(0.05)
    raise RuntimeError("the LLC never listened")


def _frame_ticks(run: Path, since_ns: int | None = None) -> list[tuple[int, int]]:
    """(log time of the tick, valve mask) of every logged tick (a frame is logged at its end),
    or of the frames logged from `since_ns` on (those that hold every tick after it)."""
    out = []
    for m in iter_run(run, topics=["/llc/ticks"], start_ns=since_ns):
        fr = T.decode(T.BY_NAME["/llc/ticks"], m.data)
        hz = fr["tick_hz"]
        period_ns = len(fr["valve_mask"]) * 1_000_000_000 // hz
        for k, mask in enumerate(fr["valve_mask"]):
            out.append((m.log_time_ns - period_ns + (k + 1) * 1_000_000_000 // hz, mask))
    return out


def safe_after_last_command(run: Path, min_gap_s: float = 0.2) -> list[dict[str, Any]]:
    """Per silence on the link (good frames received more than `min_gap_s` apart; the silence
    ends with the next good frame, a new HLC's HELLO say, since a new session may drive valves
    before its first command): the last good command (FOOT_FORCES / JOINT_SETPOINTS) before
    it, the first tick after that from which every valve stays clear until the silence ends,
    and the delay between them (None if they never all were)."""
    good = [(m.log_time_ns, f["msg_type"]) for m in iter_run(run, topics=["/llc/link"])
            if (f := T.decode(T.BY_NAME["/llc/link"], m.data))["direction"] == 0 and f["result"] == "ok"]
    commands = (cat.FootForces.TYPE_ID, cat.JointSetpoints.TYPE_ID)
    ticks = _frame_ticks(run)
    out = []
    last_command = None
    for (t0, kind0), (b, _) in itertools.pairwise(good):
        if kind0 in commands:
            last_command = t0
        if b - t0 < min_gap_s * 1e9 or last_command is None:
            continue
        a = last_command
        clear_from = None
        for at, mask in ticks:
            if not a <= at < b:
                continue
            if mask:
                clear_from = None
            elif clear_from is None:
                clear_from = at
        out.append({"last_command_ns": a, "resumed_ns": b, "safe_ns": clear_from,
                    "delay_ms": None if clear_from is None else (clear_from - a) / 1e6,
                    "gap_s": (b - a) / 1e9})
    return out


def _driven_after(run: Path, t_ns: int) -> bool:
    return any(mask for at, mask in _frame_ticks(run, since_ns=t_ns) if at > t_ns)


def wait_driven_after(run: Path, t_ns: int, procs: list[subprocess.Popen[str]],
                      timeout: float = SESSION_TIMEOUT_S) -> None:
    """Until the LLC's log (read as it is written) shows a valve driven at a tick after `t_ns`
    (Unix ns): a session has taken over the valves again after the fault. On a loaded machine
    the first sessions after it may trip the watchdog before their commands drive anything;
    that only takes longer."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if _driven_after(run, t_ns):
            return
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{p.args!r} exited {p.returncode} before the valves were driven again")
        time.sleep(POLL_S)
    raise RuntimeError(f"no valve driven within {timeout:g} s after the fault")


def _fault_figures(run: Path, llc_summary: dict[str, Any], fault_ns: int) -> dict[str, Any]:
    """The figures of the silence the staged fault made: the first to end after `fault_ns`
    (Unix ns, the moment it was staged; a command already on the line may still arrive just
    after it, so the silence need not span it). Not the longest: on a loaded machine a stall
    elsewhere in the run can be as long, and the figures would be those of a silence nothing
    staged."""
    gaps = [g for g in safe_after_last_command(run) if g["resumed_ns"] > fault_ns]
    fault = min(gaps, key=lambda g: g["resumed_ns"]) if gaps else None
    return {
        "safe_ms": None if fault is None else fault["delay_ms"],
        "silence_s": None if fault is None else fault["gap_s"],
        "driven_again": fault is not None and _driven_after(run, fault["resumed_ns"]),
        "llc_connections": llc_summary["transport"].get("accepted"),
        "llc_handshakes": llc_summary["handshakes"],
        "watchdog_trips": llc_summary["watchdog_trips"],
        "valves_safe_at_end": llc_summary["valves_safe_at_end"],
    }


def _start_llc(run: Path, port: int) -> subprocess.Popen[str]:
    llc = subprocess.Popen(cli("llc", "--hal", "sim", "--port", f"tcp-listen://127.0.0.1:{port}",
                               "--log", str(run), "--duration", "120", "--json"),
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_listening(port, llc)
    return llc


STATUS_PER_S = 4  # `robot3 hlc --status` lines a second (tools.hlc_cmd)


class StatusLines:
    """Every status line of an HLC run with `--status`, read off its stderr by a thread as it
    comes (so the pipe never fills and no line waits in a buffer), each with its arrival time."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        self.proc = proc
        self.lines: list[tuple[float, str]] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, args=(proc.stderr,), daemon=True)
        self._thread.start()

    def _read(self, stream: Any) -> None:
        for line in stream:
            if line.startswith(STATUS_PREFIX):
                with self._lock:
                    self.lines.append((time.monotonic(), line[len(STATUS_PREFIX):].strip()))

    def in_session_since(self, since: float, phase: str | None = None) -> int:
        """How many status lines in a row, up to the newest, say the HLC commands the robot (a
        phase other than waiting; with `phase`, that one), counting only those that arrived
        after `since`."""
        with self._lock:
            run = 0
            for at, text in reversed(self.lines):
                if at <= since or text.startswith("waiting") or not text.startswith(phase or ""):
                    break
                run += 1
            return run

    def wait_for_session(self, since: float = 0.0, hold_s: float = 1.0, phase: str | None = None,
                         timeout: float = SESSION_TIMEOUT_S) -> float:
        """Until the HLC has commanded the robot for `hold_s` without a break (status lines in a
        row; with `phase`, in that phase of its scenario, e.g. "standing"), all after `since`:
        its session is up and has held. Returns when. A fixed sleep would not do: how long a
        start-up or a new session takes depends on the machine's load."""
        need = max(1, round(hold_s * STATUS_PER_S))
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.in_session_since(since, phase) >= need:
                return time.monotonic()
            if self.proc.poll() is not None:
                raise RuntimeError(f"the HLC exited {self.proc.returncode}")
            time.sleep(0.05)
        raise RuntimeError(f"the HLC did not hold a session for {hold_s:g} s within {timeout:g} s "
                           f"(last status: {self.lines[-1][1] if self.lines else 'none'})")


def _stop(proc: subprocess.Popen[str]) -> tuple[str, str]:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    if proc.returncode != 0:
        raise RuntimeError(f"{proc.args!r} exited {proc.returncode}: {err.strip()}")
    return out, err


def hlc_argv(port: str, *more: str) -> list[str]:
    """`robot3 hlc` on `port`, standing the robot up with status lines, as the staging runs it."""
    sets = [a for kv in HLC_SETS for a in ("--set", kv)]
    return cli("hlc", "--port", port, "--scenario", "stand", "--status", *sets, *more)


def _hlc(port: str) -> tuple[subprocess.Popen[str], StatusLines]:
    proc = subprocess.Popen(hlc_argv(port, "--json"),
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, StatusLines(proc)


def kill9_hlc(workdir: Path) -> dict[str, Any]:
    """kill -9 of the HLC mid-stand, then a new HLC (module doc)."""
    port, run = free_port(), workdir / "kill9"
    llc = _start_llc(run, port)
    procs: list[subprocess.Popen[str]] = [llc]
    try:
        first, first_status = _hlc(f"socket://127.0.0.1:{port}")
        procs.append(first)
        first_status.wait_for_session(hold_s=FAULT_AFTER_S)  # standing up
        fault_ns = time.time_ns()
        first.send_signal(signal.SIGKILL)
        first.wait(10)
        time.sleep(HLC_ABSENT_S)  # the fault: no HLC at all
        resumed_from = time.time_ns()
        second, _ = _hlc(f"socket://127.0.0.1:{port}")
        procs.append(second)
        wait_driven_after(run, resumed_from, [llc, second])
        second_out, _ = _stop(second)
        out, _ = _stop(llc)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    return {**_fault_figures(run, json.loads(out), fault_ns),
            "new_hlc_handshakes": json.loads(second_out)["handshakes"]}


class CuttableProxy:
    """A TCP relay the bench can cut and restore: the HLC dials it, it dials the LLC. A cut
    closes both connections (what a pulled cable looks like to each end, at once); restored,
    it accepts the HLC's redial and dials the LLC again."""

    def __init__(self, llc_port: int) -> None:
        self.llc_port = llc_port
        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.settimeout(0.05)
        self.port = int(self.server.getsockname()[1])
        self.up = threading.Event()
        self.up.set()
        self.stop = threading.Event()
        self.pairs = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            if not self.up.is_set():
                time.sleep(0.01)
                continue
            try:
                hlc, _ = self.server.accept()
            except TimeoutError:
                continue
            try:
                llc = socket.create_connection(("127.0.0.1", self.llc_port))
            except OSError:  # the LLC has gone (the end of a run)
                hlc.close()
                continue
            self.pairs += 1
            ends = {hlc: llc, llc: hlc}
            gone = False
            while self.up.is_set() and not self.stop.is_set() and not gone:
                ready, _, _ = select.select(list(ends), [], [], 0.02)
                for s in ready:
                    try:
                        data = s.recv(65536)
                        if data:
                            ends[s].sendall(data)
                    except OSError:  # a reset by either end: the pair is over
                        data = b""
                    if not data:
                        gone = True
                        break
            hlc.close()
            llc.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.server.close()


def link_cut(workdir: Path) -> dict[str, Any]:
    """A cut of CUT_S between a running LLC and a running HLC, then restored (module doc)."""
    port, run = free_port(), workdir / "cut"
    llc = _start_llc(run, port)
    proxy = CuttableProxy(port)
    hlc: subprocess.Popen[str] | None = None
    try:
        hlc, status = _hlc(f"tcp://127.0.0.1:{proxy.port}")
        status.wait_for_session(hold_s=FAULT_AFTER_S)
        fault_ns = time.time_ns()
        proxy.up.clear()  # the cut
        time.sleep(CUT_S)
        proxy.up.set()  # restored: neither daemon restarted
        wait_driven_after(run, time.time_ns(), [llc, hlc])
        both_running = hlc.poll() is None and llc.poll() is None
        hout, _ = _stop(hlc)
        out, _ = _stop(llc)
    finally:
        for p in (hlc, llc):
            if p is not None and p.poll() is None:
                p.kill()
        proxy.close()
    hs = json.loads(hout)
    return {**_fault_figures(run, json.loads(out), fault_ns), "both_running_after": both_running,
            "relay_connections": proxy.pairs, "hlc_connects": hs["transport"].get("connects"),
            "hlc_handshakes": hs["handshakes"]}


def serial_cut(workdir: Path, cut_s: float = CUT_S) -> dict[str, Any]:
    """A cut of the emulated serial line (the relay process, `python -m protocol.relay
    --cut-on-signal`, between two ptys at 115200 bps), pulled once the session has held: the
    LLC on one end, the HLC on the other, neither restarted; nothing closes on a serial line,
    so both just hear silence, then each other."""
    run = workdir / "serial-cut"
    relay = subprocess.Popen([sys.executable, "-m", "protocol.relay", "--baud", "115200",
                              "--cut-on-signal", f"{cut_s * 1000:g}"],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    llc = hlc = None
    try:
        assert relay.stdout is not None
        ends = json.loads(relay.stdout.readline())
        llc = subprocess.Popen(cli("llc", "--hal", "sim", "--port", ends["a"], "--log", str(run),
                                   "--duration", "300", "--json"),
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        hlc, status = _hlc(ends["b"])
        status.wait_for_session(hold_s=FAULT_AFTER_S)
        fault_ns = time.time_ns()
        relay.send_signal(signal.SIGUSR1)  # the cut, from now for cut_s
        time.sleep(cut_s)
        wait_driven_after(run, time.time_ns(), [llc, hlc, relay])
        both_running = hlc.poll() is None and llc.poll() is None
        hout, _ = _stop(hlc)
        out, _ = _stop(llc)
        relay.send_signal(signal.SIGTERM)
        relay.communicate(timeout=30)
    finally:
        for p in (hlc, llc, relay):
            if p is not None and p.poll() is None:
                p.kill()
    hs = json.loads(hout)
    return {**_fault_figures(run, json.loads(out), fault_ns), "both_running_after": both_running,
            "hlc_handshakes": hs["handshakes"], "cut_s": cut_s}


def noisy_line(workdir: Path, seconds: float, byte_error_rate: float) -> dict[str, Any]:
    """The stand scenario in lockstep over a noisy emulated line, and `robot3 log check`."""
    run = workdir / "noisy"
    done = subprocess.run(cli("sim", "--scenario", "stand", "--speed", "max", "--duration", f"{seconds:g}",
                              "--byte-error-rate", f"{byte_error_rate:g}", "--log", str(run), "--json"),
                          cwd=REPO, capture_output=True, text=True, timeout=max(120.0, 10 * seconds))
    if done.returncode != 0:
        raise RuntimeError(f"robot3 sim exited {done.returncode}: {done.stderr.strip()}")
    s = json.loads(done.stdout)
    check = subprocess.run(cli("log", "check", str(run), "--json"), cwd=REPO, capture_output=True, text=True,
                           timeout=120)
    ticks = json.loads(check.stdout)["ticks"]
    return {"seconds": seconds, "byte_error_rate": byte_error_rate, "bytes_corrupted": s["bytes_corrupted"],
            "frames_rejected": s["llc_frames_rejected"] + s["hlc_frames_rejected"],
            "sensor_frames_lost": s["sensor_frames_lost"], "watchdog_trips": s["watchdog_trips"],
            "hlc_link_lost": s["hlc_link_lost"], "transactions_failed": s["transactions_failed"],
            "stood": bool(s.get("figures", {}).get("reached")),
            "log_ticks": ticks["end_tick"] - ticks["first_tick"], "log_gaps": ticks["gaps"],
            "log_ok": check.returncode == 0}


def bench_faults(seconds: float = 12.0, byte_error_rate: float = 1e-3) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="robot3-bench-faults-") as tmp:
        work = Path(tmp)
        return {"kill9_hlc": kill9_hlc(work), "link_cut": link_cut(work), "serial_cut": serial_cut(work),
                "noisy_line": noisy_line(work, seconds, byte_error_rate), "target_safe_ms": SAFE_TARGET_MS,
                "workload": "stand on the sim HAL, the daemons on the wall clock (noisy line: lockstep); "
                            f"HLC with {', '.join(HLC_SETS) or 'the packaged config'}"}
