"""`robot3 bench soak`: the shape users deploy, on the wall clock, for minutes.

The workload is `robot3 sim`'s real-time run of the default walk with the full log: the relay
(the emulated serial line), the plant in its own process, the HLC and the LLC daemons, each a
process of its own (`tools.sim_cmd.realtime_run`, the code `robot3 sim` runs). Beside it, in
the same command, the machine's own lateness: the bare real-time clock under the LLC's
`[realtime]` settings with nothing to do per tick (`robot3 latency-test`'s baseline), half of
`--baseline-seconds` just before the walk and half just after, pooled, so the tick overruns of
the soak are read as a ratio to what the machine alone costs around the same minutes (a host
whose quiet drifts over the walk moved a baseline taken only before it fourfold: 0.0083 -
0.032 % in 30 s on 2026-12-25).

While the walk runs, each process's resident memory (VmRSS of /proc/PID/status) is read every
`RSS_EVERY_S`; the report gives it at the reference time (one minute in, or half the run if
shorter: the start-up's imports and the first chunks of the log are behind it) and at the end,
and the growth between. Whether the robot fell and how far it walked come from the plant's
truth, judged in the HLC (`robot3 hlc --judge`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from config.schema import Robot3Config
from tools import netns
from tools.latency_cmd import baseline_run
from tools.sim_cmd import DaemonFailed, realtime_run

RSS_EVERY_S = 5.0
REFERENCE_S = 60.0  # RSS growth is counted from here: the "after the first minute"
SCENARIO = "walk"


class RssSampler:
    """VmRSS of each watched process every `every_s` seconds (`realtime_run`'s watch)."""

    def __init__(self, every_s: float = RSS_EVERY_S) -> None:
        self.every_s = every_s
        self.t0 = time.monotonic()
        self._next = self.t0
        self.samples: dict[str, list[tuple[float, int]]] = {}  # name -> (seconds, kB)

    def __call__(self, processes: dict[str, Any]) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.every_s
        for name, proc in processes.items():
            kb = rss_kb(proc.pid)
            if kb is not None:
                self.samples.setdefault(name, []).append((now - self.t0, kb))

    def at(self, name: str, seconds: float) -> int | None:
        """The first sample at or after `seconds` (the last one if none is)."""
        rows = self.samples.get(name, [])
        for t, kb in rows:
            if t >= seconds:
                return kb
        return rows[-1][1] if rows else None

    def report(self, duration_s: float) -> dict[str, Any]:
        reference = min(REFERENCE_S, duration_s / 2)
        out: dict[str, Any] = {"reference_s": reference, "every_s": self.every_s}
        for name, rows in sorted(self.samples.items()):
            start, end = self.at(name, reference), rows[-1][1]
            out[name.lower()] = {
                "rss_mb_at_reference": None if start is None else round(start / 1024, 2),
                "rss_mb_at_end": round(end / 1024, 2),
                "growth_mb": None if start is None else round((end - start) / 1024, 2),
                "samples": len(rows),
                "last_sample_s": round(rows[-1][0], 1),
            }
        growths = [v["growth_mb"] for v in out.values() if isinstance(v, dict) and v["growth_mb"] is not None]
        out["growth_mb_max"] = max(growths) if growths else None
        return out


def rss_pairs(rss: dict[str, Any]) -> dict[str, list[float | None]]:
    """process -> [MB at the reference time (one minute in), MB at the end]: the pinned form."""
    return {name: [row["rss_mb_at_reference"], row["rss_mb_at_end"]]
            for name, row in rss.items() if isinstance(row, dict)}


def rss_kb(pid: int) -> int | None:
    """A live process's resident set in kB, or None once it is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def soak_args(config_path: str | None, overrides: list[str]) -> argparse.Namespace:
    """What `realtime_run` reads of `robot3 sim`'s arguments, for the default walk."""
    return argparse.Namespace(config=config_path, overrides=list(overrides), scenario=SCENARIO,
                              duty_file=None, live=False, live_port=0, json=True)


def bench_soak(cfg: Robot3Config, config_path: str | None, overrides: list[str], minutes: float,
               baseline_seconds: float, two_hosts: bool = False,
               keep_log: Path | None = None) -> dict[str, Any]:
    """The soak (module docstring). `two_hosts`: the LLC (with the plant) and the HLC in two
    network namespaces, joined over TCP with authentication (a fresh key for the run) instead
    of the relay's emulated serial line (`tools.netns`; root and iproute2). `keep_log`: the
    run directory the logs go to and stay in (else a temporary one, removed)."""
    duration = minutes * 60.0
    before = baseline_run(cfg, baseline_seconds / 2.0)
    sampler = RssSampler()
    with tempfile.TemporaryDirectory(prefix="robot3-soak-") as work, contextlib.ExitStack() as stack:
        log_dir, sets, hosts = keep_log or Path(work) / "run", list(overrides), None
        if two_hosts:
            hosts = stack.enter_context(netns.two_hosts())
            key = Path(work) / "link.key"
            key.write_bytes(os.urandom(32).hex().encode())
            sets.append(f"link.auth_key_file={key}")
        wall = time.perf_counter()
        try:
            run = realtime_run(soak_args(config_path, sets), cfg, duration, log_dir, sampler, hosts=hosts)
        except DaemonFailed as exc:
            return {"workload": workload(minutes, two_hosts), "failed": str(exc), "baseline": before}
        wall = time.perf_counter() - wall
        log_mb = sum(p.stat().st_size for p in log_dir.rglob("*") if p.is_file()) / 2**20
    base = pooled_baseline(before, baseline_run(cfg, baseline_seconds / 2.0))
    figures = soak_figures(run, base, sampler.report(duration), minutes, wall, log_mb)
    figures["workload"] = workload(minutes, two_hosts)
    figures["two_hosts"] = two_hosts
    if two_hosts:  # the authentication held: every frame of the run's own peer was accepted
        figures["unauthenticated_frames"] = {name: run[name.lower()]["decoder"].get("unauthenticated")
                                             for name in ("LLC", "HLC")}
    return figures


def pooled_baseline(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """The two halves of the bare clock as one: counts summed, fractions of the sum, the worst
    lateness of both; each half's own figures (percentiles too) under `before` and `after`."""
    ticks = before["ticks"] + after["ticks"]
    overruns = before["overruns"] + after["overruns"]
    skipped = before["skipped_ticks"] + after["skipped_ticks"]
    return {"ticks": ticks, "overruns": overruns, "skipped_ticks": skipped,
            "overrun_fraction": overruns / ticks, "skipped_fraction": skipped / ticks,
            "late_max_us": max(before["late_max_us"], after["late_max_us"]), "rt": before["rt"],
            "before": before, "after": after}


def workload(minutes: float, two_hosts: bool = False) -> str:
    shape = ("plant + llc in one network namespace, hlc in another, over TCP with authentication"
             if two_hosts else "relay + plant + hlc + llc processes")
    return (f"robot3 sim at real-time speed, scenario {SCENARIO}, {minutes:g} min, with the log: {shape}")


def soak_figures(run: dict[str, Any], base: dict[str, Any], rss: dict[str, Any], minutes: float,
                 wall_s: float, log_mb: float) -> dict[str, Any]:
    llc, figures = run["llc"], run.get("figures") or {}
    fraction = run["overruns"] / max(1, run["ticks"])
    ratio = fraction / base["overrun_fraction"] if base["overrun_fraction"] > 0 else math.inf
    return {
        "workload": workload(minutes),
        "minutes": minutes,
        "wall_seconds": round(wall_s, 1),
        "interrupted": run["interrupted"],
        # the pinned counts are the walk's: the run's end (the HLC stopping first) trips the
        # LLC's watchdog and ends the HLC's session once by design, and is not counted
        "watchdog_trips": run["watchdog_trips_before_end"],
        "overrun_trips": llc["overrun_trips"],
        "link_lost": run["hlc_link_lost_before_end"],
        "watchdog_trips_with_end": run["watchdog_trips"],
        "recoveries": len(run.get("recoveries", [])),  # the walk re-entered after a lost session
        "valves_safe_at_end": run["valves_safe_at_end"],
        "fell": figures.get("fell"),  # from the plant's truth: lowest height under half standing
        "travel_m": figures.get("travel_m"),  # forward, along x: a circling walk ends behind
        "path_m": figures.get("path_m"),  # the distance walked, along the body's path
        "heading_change_deg": figures.get("heading_change_deg"),
        "figures": figures,
        "ticks": run["ticks"],
        "overruns": run["overruns"],
        "overrun_fraction": fraction,
        "late_max_us": run["late_max_us"],
        # a stall is one overrun (its first tick) and its ticks skipped (`llc.runner`), in both
        "skipped_ticks": llc.get("skipped_ticks"),
        "skipped_fraction": (llc.get("skipped_ticks") or 0) / max(1, run["ticks"]),
        "baseline": base,
        "baseline_overrun_fraction": base["overrun_fraction"],
        "overrun_ratio_to_baseline": None if math.isinf(ratio) else round(ratio, 2),
        "loop_latency_p50_ms": run["loop_latency_p50_ms"],
        "loop_latency_p99_ms": run["loop_latency_p99_ms"],
        "hlc_latency_p99_ms": run["latency_p99_ms"],
        "delivered_fraction_in_session": run["delivered_fraction_in_session"],
        "plant_behind_max_ticks": (run.get("plant") or {}).get("behind_max_ticks"),
        # ticks the plant went on through while the LLC stalled, on the held outputs
        "plant_held_ticks": (run.get("plant") or {}).get("held_ticks"),
        "rss": rss,
        "rss_mb": rss_pairs(rss),
        "log_mb": round(log_mb, 1),
    }

