"""`robot3 bench soak`: the deployed shape on the wall clock with its baseline and memory.

The short run checks what the report is made of (every process's memory read, the baseline
as long as asked, the tick figures the LLC counted, the walk judged on the plant's truth); the
figures themselves (zero trips, the ratio to the baseline, flat memory) are the bench's to
print on a quiet machine, not a test's to assert on a busy one.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.marks import WALL_CLOCK_DAEMONS
from tools.bench_soak import RssSampler, rss_kb

REPO = Path(__file__).resolve().parents[1]


class _Proc:
    def __init__(self, pid: int) -> None:
        self.pid = pid


def test_rss_is_read_from_proc_and_a_gone_process_reads_none() -> None:
    kb = rss_kb(os.getpid())
    assert kb is not None and kb > 1024  # an interpreter with numpy is more than a megabyte
    assert rss_kb(2**22 + 12345) is None  # above pid_max's default: no such process


def test_rss_growth_is_counted_from_the_reference_time() -> None:
    sampler = RssSampler(every_s=0.0)
    sampler.samples = {"LLC": [(0.0, 1000), (40.0, 2048), (61.0, 4096), (600.0, 9216)],
                       "relay": [(0.0, 512)]}
    report = sampler.report(duration_s=600.0)
    assert report["reference_s"] == 60.0
    assert report["llc"]["rss_mb_at_reference"] == 4.0 and report["llc"]["rss_mb_at_end"] == 9.0
    assert report["llc"]["growth_mb"] == 5.0 and report["growth_mb_max"] == 5.0
    # a run shorter than two minutes counts from its middle; a process seen only before then
    # is counted from its last sample
    short = sampler.report(duration_s=60.0)
    assert short["reference_s"] == 30.0 and short["llc"]["rss_mb_at_reference"] == 2.0
    assert short["relay"]["growth_mb"] == 0.0


def test_the_sampler_reads_each_process_at_most_once_per_interval() -> None:
    sampler = RssSampler(every_s=3600.0)
    me = _Proc(os.getpid())
    sampler({"HLC": me})
    sampler({"HLC": me})
    assert len(sampler.samples["HLC"]) == 1


def test_bench_soak_is_run_by_name_only() -> None:
    from tools.bench_cmd import BENCHES, NOT_IN_ALL, summary

    assert "soak" in BENCHES and "soak" in NOT_IN_ALL
    assert "all but soak" in summary()


@WALL_CLOCK_DAEMONS
def test_a_short_soak_reports_the_walk_its_baseline_and_every_processs_memory(tmp_path: Path) -> None:
    run = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "tools.cli", "bench", "soak", "--minutes", "0.1",
                           "--baseline-seconds", "0.5", "--log", str(run), "--json"],
                          capture_output=True, text=True, timeout=170, cwd=REPO)
    assert done.returncode == 0, done.stderr
    s = json.loads(done.stdout.strip().splitlines()[-1])
    assert "failed" not in s, s.get("failed")
    assert "walk" in s["workload"] and "plant" in s["workload"] and s["minutes"] == 0.1
    # the baseline ran as long as asked, under the LLC's real-time settings, in this command
    assert s["baseline"]["ticks"] == 4000 and set(s["baseline"]["rt"]) >= {"sched_fifo", "cpu_affinity"}
    before, after = s["baseline"]["before"], s["baseline"]["after"]  # half before the walk, half after
    assert before["ticks"] == after["ticks"] == 2000
    assert s["baseline"]["overruns"] == before["overruns"] + after["overruns"]
    assert s["ticks"] == 48_000 and 0 <= s["overruns"] <= s["ticks"]
    assert s["overrun_fraction"] == pytest.approx(s["overruns"] / s["ticks"])
    assert s["skipped_fraction"] == pytest.approx(s["skipped_ticks"] / s["ticks"])
    assert 0 <= s["baseline"]["skipped_ticks"] <= 4000
    if s["baseline"]["overruns"]:
        ratio = s["overrun_fraction"] / s["baseline"]["overrun_fraction"]
        assert s["overrun_ratio_to_baseline"] == pytest.approx(ratio, abs=0.01)
    # every process's memory was read while the LLC ran, the last reading near the end
    for name in ("llc", "hlc", "plant", "relay"):
        row = s["rss"][name]
        assert row["samples"] >= 1 and row["rss_mb_at_end"] > 1.0, name
    assert s["rss"]["growth_mb_max"] is not None
    # the pinned keys (CONTRACTS.md): the same figures under the names outside checks read
    assert s["rss_mb"]["llc"] == [s["rss"]["llc"]["rss_mb_at_reference"], s["rss"]["llc"]["rss_mb_at_end"]]
    assert s["baseline_overrun_fraction"] == s["baseline"]["overrun_fraction"]
    assert s["watchdog_trips"] <= s["watchdog_trips_with_end"] and isinstance(s["link_lost"], int)
    # the walk judged on the plant's truth; the log written, and kept where --log said
    assert sorted(p.name for p in run.iterdir()) == ["hlc.mcap", "llc.mcap", "sim.mcap"]
    assert isinstance(s["fell"], bool) and isinstance(s["travel_m"], float)
    assert s["path_m"] >= abs(s["travel_m"]) - 0.01 and isinstance(s["heading_change_deg"], float)
    assert s["log_mb"] > 0 and s["valves_safe_at_end"] is True
    assert s["machine"]["cpus"] >= 1
    # a second soak into the same folder is refused before anything runs
    again = subprocess.run([sys.executable, "-m", "tools.cli", "bench", "soak", "--minutes", "0.1",
                            "--log", str(run), "--json"],
                           capture_output=True, text=True, timeout=60, cwd=REPO)
    assert again.returncode != 0 and "exists already" in again.stderr


@WALL_CLOCK_DAEMONS
def test_the_two_host_soak_walks_over_authenticated_tcp_between_two_namespaces() -> None:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 for network namespaces")
    done = subprocess.run([sys.executable, "-m", "tools.cli", "bench", "soak", "--two-hosts", "--minutes",
                           "0.1", "--baseline-seconds", "0.5", "--json"],
                          capture_output=True, text=True, timeout=170, cwd=REPO)
    if done.returncode == 2 and "namespaces unavailable" in done.stderr:
        pytest.skip(done.stderr.strip())
    assert done.returncode == 0, done.stderr
    s = json.loads(done.stdout.strip().splitlines()[-1])
    assert "failed" not in s, s.get("failed")
    assert s["two_hosts"] is True and "network namespace" in s["workload"] and "TCP" in s["workload"]
    # the walk ran its whole time on the wall clock over the TCP link, with a session: sensor
    # frames went up and commands came down, and none of the peer's frames failed the key
    assert s["ticks"] == 48_000 and s["delivered_fraction_in_session"] is not None
    assert "travel_m" in s["figures"] and isinstance(s["fell"], bool)
    assert s["unauthenticated_frames"] == {"LLC": 0, "HLC": 0}
    assert set(s["rss"]) >= {"llc", "hlc", "plant"} and "relay" not in s["rss"]
