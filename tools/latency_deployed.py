"""`robot3 latency-test` on the deployed LLC: the daemon as users run it, judged on its ticks.

What runs is `robot3 sim`'s real-time shape (`tools.sim_cmd.realtime_run`, the same code): the
LLC daemon (`robot3 llc`: its own law, its link thread, its full log) on the HAL named by
`--hal`, and, at the far end of the emulated serial line (the pty relay at `link.baud`), the HLC
daemon standing the robot up (`stand`): a real session at the real rates — a sensor frame every
period up, the foot forces and joint set-points of every period down, the status and the
transactions. With `--hal sim` the virtual robot runs in its own process, as in `robot3 sim`.
The lateness is the LLC's tick loop's own (its histogram, in its summary). The HLC is there
for its traffic, not judged: with the `null` HAL its sensors read mid-scale and what it commands
is not a posture; it still steps, sends and transacts every period.

`--baseline`, run in this process right after the daemons have ended, is the bare clock under
the same `[realtime]` settings: the machine's own lateness; the report gives the ratio of the
two overrun fractions. `--scheduler-only` (`tools.latency_cmd`) is the scheduler alone.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path
from typing import Any

from config.schema import Robot3Config
from tools.sim_cmd import realtime_run

SCENARIO = "stand"  # the HLC's part: a session and its traffic at the real rates


def workload(hal: str) -> str:
    where = " (the virtual Robot 3 in a process of its own)" if hal == "plant" else ""
    return (f"the deployed LLC daemon (robot3 llc: its law, link thread and log) on the {hal} HAL{where}; "
            f"session traffic from the HLC daemon (scenario {SCENARIO}) over the emulated "
            "serial line (pty relay)")


def deployed_args(args: argparse.Namespace) -> argparse.Namespace:
    """What `realtime_run` reads of `robot3 sim`'s arguments, for this run. The HAL is not an
    override: `realtime_run` gives the LLC `--hal` from the config it is handed (`plant`, the
    plant process's, for `sim`), and an override would win over it in every daemon."""
    return argparse.Namespace(config=args.config, overrides=list(args.overrides),
                              scenario=SCENARIO, duty_file=None, live=False, live_port=0, json=True)


def run_deployed(args: argparse.Namespace, cfg: Robot3Config) -> dict[str, Any]:
    """The daemons for `args.seconds`, with the log in a folder removed afterwards; the LLC's
    tick figures under latency-test's keys. Raises `tools.sim_cmd.DaemonFailed`."""
    with tempfile.TemporaryDirectory(prefix="robot3-latency-") as log_dir:
        run = realtime_run(deployed_args(args), cfg, args.seconds, Path(log_dir),
                           llc_args=["--mlock"] if args.mlock else [])
        log_mb = sum(p.stat().st_size for p in Path(log_dir).rglob("*") if p.is_file()) / 2**20
    return deployed_report(run, log_mb)


def deployed_report(run: dict[str, Any], log_mb: float) -> dict[str, Any]:
    llc = run["llc"]
    ticks = max(1, llc["ticks"])
    return {
        "mode": "deployed",
        "workload": workload(llc["hal"]),
        "tick_hz": llc["tick_hz"],
        "ticks": llc["ticks"],  # run or skipped: the histogram has a stall's lateness once
        "late_p50_us": float(llc["late_p50_us"]),
        "late_p99_us": float(llc["late_p99_us"]),
        "late_p999_us": float(llc["late_p999_us"]),
        "late_max_us": float(llc["late_max_us"]),
        "overruns": llc["overruns"],
        "overrun_fraction": llc["overruns"] / ticks,
        "skipped_ticks": llc["skipped_ticks"],
        "skip_events": llc["skip_events"],
        "late_histogram": llc["late_histogram"],
        "seconds": llc["wall_seconds"],
        "stopped_early": bool(run["interrupted"]),
        "hal": llc["hal"],
        "pulse_scheme": llc["pulse_scheme"],
        "rt": llc["rt"],
        "rt_detail": llc["rt_detail"],
        "switch_interval_us": llc.get("switch_interval_us"),
        # the link it carried: a session held, its traffic, its loop
        "sensor_frames_sent_in_session": llc["sensor_frames_sent_in_session"],
        "frames_in": llc["frames_in"],
        "link_passes": llc["link_passes"],
        "watchdog_trips": run["watchdog_trips_before_end"],
        "overrun_trips": llc["overrun_trips"],
        "loop_latency_p50_ms": run["loop_latency_p50_ms"],
        "loop_latency_p99_ms": run["loop_latency_p99_ms"],
        "log_mb": round(log_mb, 1),
    }


def ratio_to_baseline(report: dict[str, Any], baseline: dict[str, Any]) -> float | None:
    """The deployed overrun fraction over the bare clock's (None: the bare clock had none)."""
    base = baseline["overruns"] / max(1, baseline["ticks"])
    if base <= 0.0:
        return None
    ratio = (report["overruns"] / max(1, report["ticks"])) / base
    return round(ratio, 2) if math.isfinite(ratio) else None
