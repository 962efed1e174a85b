"""Deployment pieces: `robot3 llc --check-rt` on made-up machines, the daemons'
rotating run directories (`--log-root`), and the systemd units under deploy/systemd/."""

from __future__ import annotations

import configparser
import json
import resource
from pathlib import Path

import pytest

from config import load_config
from llc.rtcheck import CAP_IPC_LOCK, CAP_SYS_NICE, SystemReader, check_machine, parse_cpu_list, report
from tools.cli import main
from tools.common import new_run_dir
from tools.errors import UsageError

CFG = load_config()  # [realtime] cpu 1, fifo_priority 80, spin_s 50 us at 8 kHz
UNITS = Path(__file__).resolve().parent.parent / "deploy" / "systemd"


def machine(files: dict[str, str], version: str = "#1 SMP PREEMPT_DYNAMIC", caps: int = 0,
            rtprio: int = 0, memlock: int = 65536, cpus: int = 4) -> SystemReader:
    status = f"Name:\tpython\nCapEff:\t{caps:016x}\n"

    def rlimit(which: int) -> tuple[int, int]:
        return (rtprio, rtprio) if which == resource.RLIMIT_RTPRIO else (memlock, memlock)

    all_files = {"/proc/self/status": status, **files}
    return SystemReader(read=all_files.get, glob=lambda pat: sorted(
        {p.rsplit("/", 1)[0] for p in all_files if p.startswith(pat.removesuffix("*"))}),
        rlimit=rlimit, kernel_version=version, cpu_count=cpus, affinity=frozenset(range(cpus)))


def by_name(sysr: SystemReader, cfg=CFG) -> dict[str, object]:  # type: ignore[no-untyped-def]
    return {c.name: c for c in check_machine(cfg, sysr)}


READY = {
    "/sys/kernel/realtime": "1",
    "/sys/devices/system/cpu/isolated": "1,3",
    "/sys/devices/system/cpu/nohz_full": "1",
    "/sys/devices/system/cpu/cpu1/topology/thread_siblings_list": "1,3",
    "/sys/devices/system/cpu/cpu1/cpufreq/scaling_governor": "performance",
    "/sys/devices/system/cpu/cpu1/cpuidle/state0/latency": "0",
    "/sys/devices/system/cpu/cpu1/cpuidle/state0/name": "POLL",
    "/sys/devices/system/cpu/cpu1/cpuidle/state1/latency": "100",
    "/sys/devices/system/cpu/cpu1/cpuidle/state1/name": "C6",
    "/sys/devices/system/cpu/cpu1/cpuidle/state1/disable": "1",
    "/sys/devices/system/clocksource/clocksource0/current_clocksource": "tsc",
    "/proc/sys/kernel/sched_rt_runtime_us": "950000",
    "/proc/sys/kernel/sched_rt_period_us": "1000000",
}


def test_a_tuned_rt_machine_is_ready() -> None:
    rep = report(check_machine(CFG, machine(READY, caps=1 << CAP_SYS_NICE | 1 << CAP_IPC_LOCK)))
    assert rep["ready"] and rep["not_ready"] == []
    values = {c["check"]: c["value"] for c in rep["checks"]}
    assert values["preemption"] == "PREEMPT_RT"
    assert "POLL: 0 us" in values["idle states"]  # the disabled C6 does not count


def test_an_untuned_desktop_says_what_to_change() -> None:
    files = {**READY, "/sys/kernel/realtime": "0", "/sys/devices/system/cpu/isolated": "",
             "/sys/devices/system/cpu/cpu1/cpufreq/scaling_governor": "schedutil",
             "/sys/devices/system/cpu/cpu1/cpuidle/state1/disable": "0",
             "/sys/devices/system/clocksource/clocksource0/current_clocksource": "hpet"}
    checks = by_name(machine(files, version="#1 SMP PREEMPT_DYNAMIC"))
    failed = {n for n, c in checks.items() if c.ok is False}  # type: ignore[attr-defined]
    assert failed == {"preemption", "isolated cpu", "smt sibling", "governor", "idle states", "clocksource",
                      "sched_fifo", "memory lock"}
    assert "isolcpus=1" in checks["isolated cpu"].advice  # type: ignore[attr-defined]
    assert "C6: 100 us" in checks["idle states"].value  # type: ignore[attr-defined]
    assert "LimitRTPRIO" in checks["sched_fifo"].advice  # type: ignore[attr-defined]


def test_preemption_models() -> None:
    full = by_name(machine({**READY, "/sys/kernel/realtime": "0"}, version="#1 SMP PREEMPT Mon"))
    assert full["preemption"].ok is True  # type: ignore[attr-defined]
    dyn = by_name(machine({**READY, "/sys/kernel/realtime": "0",
                           "/sys/kernel/debug/sched/preempt": "none voluntary (full)"}))
    assert dyn["preemption"].ok is True  # type: ignore[attr-defined]
    vol = by_name(machine({**READY, "/sys/kernel/realtime": "0",
                           "/sys/kernel/debug/sched/preempt": "none (voluntary) full"}))
    assert vol["preemption"].ok is False  # type: ignore[attr-defined]


def test_limits_and_throttling() -> None:
    enough = by_name(machine(READY, rtprio=80, memlock=resource.RLIM_INFINITY))
    assert enough["sched_fifo"].ok and enough["memory lock"].ok  # type: ignore[attr-defined]
    low = by_name(machine(READY, rtprio=50))
    assert low["sched_fifo"].ok is False  # type: ignore[attr-defined]
    spinning = load_config(None, ["realtime.spin_s=0.00012"])  # 120 us of every 125: 96 %
    assert by_name(machine(READY), spinning)["rt throttling"].ok is False  # type: ignore[attr-defined]
    off = by_name(machine({**READY, "/proc/sys/kernel/sched_rt_runtime_us": "-1"}))
    assert off["rt throttling"].ok is True and "runaway" in off["rt throttling"].advice  # type: ignore[attr-defined]


def test_no_cpufreq_and_an_unpinned_or_missing_tick_cpu() -> None:
    files = {k: v for k, v in READY.items() if "cpufreq" not in k}
    assert by_name(machine(files))["governor"].ok is None  # type: ignore[attr-defined]
    unpinned = load_config(None, ["realtime.cpu=-1"])
    assert by_name(machine(READY), unpinned)["tick cpu"].ok is False  # type: ignore[attr-defined]
    assert by_name(machine(READY, cpus=1))["tick cpu"].ok is False  # type: ignore[attr-defined]


def test_cpu_lists() -> None:
    assert parse_cpu_list("0-2,5, 7-8") == {0, 1, 2, 5, 7, 8}
    assert parse_cpu_list("") == set() and parse_cpu_list(None) == set()


def test_check_rt_on_this_machine(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["llc", "--check-rt", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert {c["check"] for c in rep["checks"]} >= {"preemption", "tick cpu", "sched_fifo", "rt throttling"}
    assert isinstance(rep["ready"], bool)


# ---- rotating run directories ------------------------------------------------------------------
def test_each_start_gets_a_new_run_directory_and_the_oldest_go(tmp_path: Path) -> None:
    root = tmp_path / "logs"
    made = []
    for k in range(5):
        made.append(new_run_dir(root, "llc", 3, ("llc", "sim"), now=1_700_000_000 + 60 * k))
        assert made[-1].is_dir() and made[-1].parent == root
        assert len(list(root.glob("*-llc-*"))) == min(k + 1, 3)
    other = new_run_dir(root, "hlc", 3, ("hlc",), now=1_600_000_000)  # another role: not pruned by llc's
    (root / "notes").mkdir()  # nor anything not named as a run directory
    new_run_dir(root, "llc", 3, ("llc", "sim"), now=1_700_000_000 + 600)
    left = sorted(p.name for p in root.iterdir())
    assert len([n for n in left if "-llc-" in n]) == 3 and other.name in left and "notes" in left
    assert not made[0].exists() and not made[2].exists() and made[3].exists() and made[4].exists()


def test_log_root_through_the_daemon(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "logs"
    for _ in range(2):
        assert main(["llc", "--hal", "null", "--port", "loop://", "--duration", "0.3",
                     "--log-root", str(root), "--keep", "5", "--json"]) == 0
        capsys.readouterr()
    runs = sorted(root.iterdir())
    assert len(runs) == 2 and all((r / "llc.mcap").exists() for r in runs)  # never one directory twice
    assert main(["llc", "--log", str(tmp_path / "x"), "--log-root", str(root)]) == 2


def test_both_log_options_is_a_usage_error(tmp_path: Path) -> None:
    from argparse import Namespace

    from tools.common import log_dir_from

    with pytest.raises(UsageError, match="not both"):
        log_dir_from(Namespace(log=str(tmp_path / "a"), log_root=str(tmp_path / "b"), keep=3), "llc",
                     ("llc",))
    with pytest.raises(UsageError, match="--keep"):
        log_dir_from(Namespace(log=None, log_root=str(tmp_path / "b"), keep=0), "llc", ("llc",))


# ---- systemd units -----------------------------------------------------------------------------
@pytest.mark.parametrize("role", ["llc", "hlc"])
def test_the_units_are_notify_services_with_a_watchdog_that_stop_on_sigterm(role: str) -> None:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.read(UNITS / f"robot3-{role}.service")
    svc = unit["Service"]
    assert svc["Type"] == "notify" and svc["NotifyAccess"] == "main" and svc["KillSignal"] == "SIGTERM"
    assert float(svc["WatchdogSec"].removesuffix("s")) >= 1 and svc["Restart"] == "on-failure"
    argv = svc["ExecStart"].split()
    assert argv[0].endswith("/robot3") and argv[1] == role and "--log-root" in argv
    if role == "llc":
        assert "CAP_SYS_NICE" in svc["AmbientCapabilities"] and svc["LimitMEMLOCK"] == "infinity"
    # every option the unit passes is one the command accepts
    from tools.cli import build_parser

    opts = [a for a in argv[2:] if a.startswith("--")]
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices[role]  # type: ignore[union-attr]
    known = {s for a in sub._actions for s in a.option_strings}
    assert set(opts) <= known, set(opts) - known


def test_the_llc_reports_each_real_time_step_at_start_up(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "rt"
    assert main(["llc", "--hal", "null", "--port", "loop://", "--duration", "0.3", "--log", str(run),
                 "--json"]) == 0
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.startswith("robot3 llc: real-time: ")]
    steps = {line.split()[3] for line in lines if "applied" in line}
    assert {"cpu_affinity", "gc_freeze", "sched_fifo", "timer_slack", "mlockall"} <= steps
    assert all(" applied: " in line or " NOT applied: " in line or "note:" in line for line in lines)
    summary = json.loads(captured.out)
    assert set(summary["rt_detail"]) == set(summary["rt"]) and all(summary["rt_detail"].values())
    from mcaplog import topics as T
    from mcaplog.reader import iter_run

    events = [T.decode(T.BY_NAME["/llc/events"], m.data)["message"]
              for m in iter_run(run, topics=["/llc/events"])]
    assert any(e.startswith("real-time: gc_freeze") for e in events)  # and in the log
