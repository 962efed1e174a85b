"""`LatencyHistogram` on known data, and `robot3 latency-test` end to end (very short runs;
nothing here asserts anything about the machine's speed)."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Sequence

import pytest
from hypothesis import given
from hypothesis import strategies as st

from config.schema import Robot3Config
from hal.null import NullHal
from llc.latency import LatencyHistogram
from tests.marks import WALL_CLOCK_DAEMONS
from tools import latency_cmd
from tools.cli import main

CONTRACT_KEYS = ("tick_hz", "ticks", "late_p50_us", "late_p99_us", "late_p999_us",
                 "late_max_us", "overruns")


def filled(values: Sequence[int], tick_ns: int = 125_000) -> LatencyHistogram:
    hist = LatencyHistogram(tick_ns)
    for v in values:
        hist.record(v)
    return hist


# ---- LatencyHistogram ------------------------------------------------------------------
def test_percentiles_are_bin_upper_edges_on_known_data() -> None:
    # 1000 ticks: 900 at 0.05 us, 90 at 9.95 us, 9 at 49.95 us, 1 at 300 us
    hist = filled([50] * 900 + [9_950] * 90 + [49_950] * 9 + [300_000])
    assert hist.percentile_ns(0.5) == 100
    assert hist.percentile_ns(0.9) == 100
    assert hist.percentile_ns(0.99) == 10_000
    assert hist.percentile_ns(0.999) == 50_000
    assert hist.percentile_ns(1.0) == 300_000
    s = hist.summary()
    assert (s.ticks, s.late_p50_us, s.late_p99_us, s.late_p999_us) == (1000, 0.1, 10.0, 50.0)
    assert s.late_max_us == 300.0 and s.overruns == 1


def test_a_percentile_never_exceeds_the_largest_lateness() -> None:
    hist = filled([1_234] * 10)
    assert hist.percentile_ns(0.5) == 1_234  # the bin's upper edge would be 1300


def test_lateness_past_the_span_lands_in_the_overflow_bin() -> None:
    hist = LatencyHistogram(125_000, span_ns=1_000_000)
    for v in [0] * 98 + [5_000_000, 7_000_000]:
        hist.record(v)
    assert hist.span_ns == 1_000_000
    assert hist.percentile_ns(0.99) == 7_000_000  # only the max is exact past the span
    assert hist.max_ns == 7_000_000 and hist.overruns == 2


def test_percentiles_by_blocks_equal_a_walk_of_every_bin() -> None:
    import random

    hist = LatencyHistogram(125_000)
    rng = random.Random(3)
    values = [int(rng.expovariate(1 / 20_000)) if rng.random() < 0.98 else rng.randrange(3_000_000)
              for _ in range(5000)]
    for v in values:
        hist.record(v)
    ordered = sorted(values)
    for q in (0.0, 0.5, 0.9, 0.99, 0.999, 1.0):
        k = max(0, -(-int(q * 1_000_000) * len(values) // 1_000_000) - 1)  # ceil(q n) - 1
        exact = ordered[k]  # the reference: the true order statistic, rounded up to its bin edge
        edge = (exact // LatencyHistogram.BIN_NS + 1) * LatencyHistogram.BIN_NS
        expected = hist.max_ns if exact >= hist.span_ns else min(edge, hist.max_ns)  # past: overflow bin
        assert hist.percentile_ns(q) == expected, q
        for block in (1, 7, 256, 100_000):
            assert hist.percentile_ns(q, block) == hist.percentile_ns(q)


def test_overruns_are_ticks_more_than_one_period_late() -> None:
    hist = filled([125_000, 125_001, 250_000, 0])
    assert hist.overruns == 2


def test_empty_histogram() -> None:
    s = LatencyHistogram(125_000).summary()
    assert s.ticks == 0 and s.late_p99_us == 0.0 and s.late_max_us == 0.0
    assert LatencyHistogram(125_000).mean_ns() == 0.0


def test_mean_reset_and_merge() -> None:
    a = filled([1_000, 3_000])
    assert a.mean_ns() == 2_000.0
    b = filled([200_000])
    a.merge(b)
    assert (a.count, a.max_ns, a.overruns) == (3, 200_000, 1)
    assert a.mean_ns() == pytest.approx(204_000 / 3)
    assert a.percentile_ns(1.0) == 200_000
    a.reset()
    assert (a.count, a.max_ns, a.overruns, a.total_ns) == (0, 0, 0, 0)
    assert a.buckets_us((1.0,)) == [0, 0]
    with pytest.raises(ValueError):
        a.merge(LatencyHistogram(125_000, span_ns=1_000))


def test_buckets_for_the_printed_histogram() -> None:
    hist = filled([500, 999, 1_000, 19_999, 20_000, 130_000])
    assert hist.buckets_us((1.0, 20.0, 125.0)) == [2, 2, 1, 1]


# ---- robot3 latency-test ---------------------------------------------------------------
def one_json(capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1, lines
    payload = json.loads(lines[0])
    assert isinstance(payload, dict)
    return payload


def test_json_has_the_contract_keys(capsys: pytest.CaptureFixture[str]) -> None:
    sigint_before = signal.getsignal(signal.SIGINT)
    assert main(["latency-test", "--scheduler-only", "--seconds", "0.05", "--json"]) == 0
    report = one_json(capsys)
    for key in CONTRACT_KEYS:
        assert key in report, key
    assert report["tick_hz"] == 8000 and report["ticks"] == 400
    for key in CONTRACT_KEYS[2:6]:
        value = report[key]
        assert isinstance(value, float) and value >= 0.0
    assert isinstance(report["overruns"], int)
    assert report["hal"] == "null" and report["stopped_early"] is False
    rt = report["rt"]
    assert isinstance(rt, dict)
    assert set(rt) == {"mlockall", "cpu_affinity", "timer_slack", "sched_fifo", "gc_freeze"}
    assert signal.getsignal(signal.SIGINT) is sigint_before


def test_baseline_runs_the_bare_clock_as_long(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["latency-test", "--scheduler-only", "--seconds", "0.02", "--baseline", "--json"]) == 0
    report = one_json(capsys)
    baseline = report["baseline"]
    assert isinstance(baseline, dict)
    assert baseline["ticks"] == report["ticks"] == 160
    assert set(baseline) == {"ticks", "skipped_ticks", *CONTRACT_KEYS[2:]}
    again = main(["latency-test", "--scheduler-only", "--seconds", "0.01", "--json"])
    assert "baseline" not in (again or one_json(capsys))


def test_human_output_has_the_histogram_and_the_settings(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["latency-test", "--scheduler-only", "--seconds", "0.02",
                 "--set", "realtime.fifo_priority=0"]) == 0
    out = capsys.readouterr().out
    assert "tick lateness" in out and "overruns" in out and "p99.9" in out
    assert "sched_fifo" in out and "not requested" in out


def test_ctrl_c_ends_at_a_frame_boundary_with_valves_safe(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    made: list[NullHal] = []

    class InterruptedHal(NullHal):
        interrupted = False

        def _do_write(self, tick: int, mask: int) -> None:
            # the first write from tick 120 on: a stall may skip tick 120 itself (llc.runner)
            if tick >= 120 and not self.interrupted:
                self.interrupted = True
                os.kill(os.getpid(), signal.SIGINT)

    def create(name: str, cfg: Robot3Config) -> NullHal:
        hal = InterruptedHal.from_config(cfg)
        made.append(hal)
        return hal

    monkeypatch.setattr(latency_cmd, "create_hal", create)
    assert main(["latency-test", "--scheduler-only", "--seconds", "10", "--json"]) == 130
    report = one_json(capsys)
    assert report["stopped_early"] is True
    ticks = report["ticks"]
    assert isinstance(ticks, int) and 120 < ticks < 80_000 and ticks % 100 == 0
    hal = made[0]
    assert not hal.is_open and hal.last_mask == 0


@pytest.mark.parametrize("argv", [["--seconds", "0"], ["--seconds", "nan"], ["--hal", "nope"]])
def test_bad_arguments_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["latency-test", "--scheduler-only", "--seconds", "0.01", *argv]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@WALL_CLOCK_DAEMONS
def test_the_default_measures_the_deployed_llc_with_its_session_and_baseline(
        capsys: pytest.CaptureFixture[str]) -> None:
    """The LLC daemon with its law, link thread and log, a session with the HLC daemon over the
    emulated line, and the bare clock as long in the same command. The figures themselves are
    the command's to print on a quiet machine; here, what they are made of. On the simulator,
    as `robot3 sim` runs it: the LLC on the plant process's backend (the HAL is handed to the
    LLC alone, not set for every daemon, which would undo it)."""
    assert main(["latency-test", "--hal", "sim", "--seconds", "3", "--baseline", "--json"]) == 0
    report = one_json(capsys)
    for key in CONTRACT_KEYS:
        assert key in report, key
    assert report["mode"] == "deployed" and "link thread" in report["workload"]
    assert report["tick_hz"] == 8000 and report["ticks"] == 24_000
    assert report["hal"] == "plant" and "process of its own" in report["workload"]
    assert 0 <= report["overruns"] <= report["ticks"]
    # every tick waited for is in the histogram: all but those skipped, of which each stall's
    # first was waited for (its lateness is the stall's)
    waited = report["ticks"] - report["skipped_ticks"] + report["skip_events"]
    assert sum(report["late_histogram"]["counts"]) == waited
    # a session carried the traffic both ways, and the log was written (whether the watchdog
    # ever tripped is the command's figure: on a machine busy with a test suite it may, once)
    assert report["sensor_frames_sent_in_session"] > 0 and report["frames_in"] > 0
    assert isinstance(report["watchdog_trips"], int) and report["log_mb"] > 0
    assert report["rt"]["sched_fifo"] in (True, False) and "link_sched_fifo" in report["rt"]
    baseline = report["baseline"]
    assert baseline["ticks"] == report["ticks"] and set(baseline["rt"]) >= {"sched_fifo", "cpu_affinity"}
    if baseline["overruns"]:
        want = (report["overruns"] / report["ticks"]) / (baseline["overruns"] / baseline["ticks"])
        assert report["overrun_ratio_to_baseline"] == pytest.approx(want, abs=0.01)
    else:
        assert report["overrun_ratio_to_baseline"] is None


@given(st.lists(st.integers(0, 3_000_000), max_size=300))
def test_bucket_counts_are_buckets_us_by_slices(lates: list[int]) -> None:
    h = LatencyHistogram(125_000)
    for late in lates:
        h.record(late)
    edges = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 125.0, 200.0, 500.0, 1000.0, 2000.0)
    assert h.bucket_counts(edges) == h.buckets_us(edges) == h.bucket_counts(edges, block=7)
    assert sum(h.bucket_counts(edges)) == len(lates)


def test_the_deployed_run_refuses_an_unknown_hal_before_starting_anything(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["latency-test", "--seconds", "1", "--hal", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0]
