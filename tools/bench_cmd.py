"""`robot3 bench NAME`: benchmarks that print figures (never pass/fail tests).

Figures are medians of repeated runs in one process, with the machine named, because these
machines are noisy. `--json` prints one object: the figures by name.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable
from typing import Any

from config import Robot3Config
from tools.common import config_from, emit_json, machine
from tools.errors import UsageError

LATER: dict[str, str] = {}


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("name", choices=[*BENCHES, "all"])
    parser.add_argument("--byte-error-rate", type=float, default=1e-3, metavar="P",
                        help="bench faults: the noisy line's byte error rate (default 1e-3)")
    parser.add_argument("--seconds", type=float, default=None,
                        help="simulated seconds per repeat (bench sim: default 5; bench protocol "
                        "runs the posture loop for at least 10; bench logger: default 60)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats; the median is reported")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def bench_sim(cfg: Robot3Config, seconds: float, repeats: int) -> dict[str, Any]:
    """The whole robot in lockstep on the virtual clock, as `robot3 sim --speed max --log DIR`
    runs it: scheduler, pulse engine, HAL plant, the LLC's and the HLC's link logic, the
    emulated 115200 bps line, and the full MCAP log (three writer processes; the loop waits
    for them rather than drop). Real-time factor = simulated s per wall s. Each repeat also
    runs once without the log, so the log's cost is a ratio measured in the same minute."""
    import shutil
    import tempfile
    from pathlib import Path

    from hlc.scenarios import ValveSweepScenario
    from timeline.lockstep import run_lockstep

    factors, plain = [], []
    received = sent = 0
    base = Path(tempfile.mkdtemp(prefix="robot3-bench-sim-"))
    try:
        for i in range(repeats):
            result = run_lockstep(cfg, ValveSweepScenario(cfg), seconds, consume=_discard,
                                  log_dir=base / f"r{i}")
            factors.append(result.ticks / cfg.llc.tick_hz / result.wall_s)
            received, sent = result.hlc.sensors.received, result.llc.node.sensor_frames_sent
            bare = run_lockstep(cfg, ValveSweepScenario(cfg), seconds, consume=_discard)
            plain.append(bare.ticks / cfg.llc.tick_hz / bare.wall_s)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    median = statistics.median(factors)
    return {
        "realtime_factor": median,
        "realtime_factors": factors,
        "realtime_factor_without_log": statistics.median(plain),
        "realtime_factors_without_log": plain,
        "us_per_tick": 1e6 / (median * cfg.llc.tick_hz),
        "ticks_per_run": round(seconds * cfg.llc.tick_hz),
        "hal": cfg.llc.hal,
        "pulse_scheme": cfg.llc.pulse_scheme,
        "valves": cfg.robot.valves,
        "tick_hz": cfg.llc.tick_hz,
        "hlc_and_link": True,
        "sensor_frames_received": received,
        "sensor_frames_sent": sent,
        "logging": True,
    }


def _discard(frame: object) -> None:
    pass


BENCHES: dict[str, Callable[[Robot3Config, argparse.Namespace], dict[str, Any]]] = {
    "sim": lambda cfg, args: bench_sim(cfg, args.seconds, args.repeats),
    "protocol": lambda cfg, args: _bench_protocol(cfg, args),
    "logger": lambda cfg, args: _bench_logger(cfg, args),
    "control": lambda cfg, args: _bench_control(cfg, args),
    "hlc": lambda cfg, args: _bench_hlc(cfg, args),
    "gpiod": lambda cfg, args: _bench_gpiod(cfg, args),
    "faults": lambda cfg, args: _bench_faults(cfg, args),
}


def summary() -> str:
    """The command's one-line help (`robot3 --help`), from the table: a new bench appears in it."""
    return f"benchmarks ({', '.join(BENCHES)}, all)"


def _bench_faults(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from tools.bench_faults import bench_faults

    # --seconds: the noisy line's run (default 12 s); the daemons run the packaged config
    return bench_faults(args.seconds if args.seconds_given else 12.0, args.byte_error_rate)


def _bench_gpiod(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from tools.bench_gpiod import bench_gpiod

    return bench_gpiod(cfg, repeats=args.repeats)


def _bench_hlc(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from tools.bench_hlc import bench_hlc

    return bench_hlc(cfg, repeats=args.repeats)


def _bench_control(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from tools.bench_control import bench_control

    # --seconds: of ticks timed per repeat (default 5 s = 400 frames at 80 Hz)
    return bench_control(cfg, frames=max(1, round(args.seconds * cfg.llc.pwm_hz)), repeats=args.repeats)


def _bench_logger(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from tools.bench_logger import bench_logger

    return bench_logger(cfg, args.seconds if args.seconds_given else 60.0)


def _bench_protocol(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from tools.bench_protocol import bench_protocol  # imports the codec only when asked

    return bench_protocol(cfg, max(args.seconds, 10.0), args.repeats)


def run(args: argparse.Namespace) -> int:
    args.seconds_given = args.seconds is not None
    if args.seconds is None:
        args.seconds = 5.0
    if args.repeats < 1 or not args.seconds > 0:
        raise UsageError("--repeats must be >= 1 and --seconds > 0")
    cfg = config_from(args)
    if args.name in LATER:
        raise UsageError(f"bench {args.name} arrives with {LATER[args.name]}")
    names = sorted(BENCHES) if args.name == "all" else [args.name]
    figures: dict[str, Any] = {}
    for name in names:
        result = BENCHES[name](cfg, args)
        figures.update(result if len(names) == 1 else {f"{name}.{k}": v for k, v in result.items()})
    figures["machine"] = machine()
    if args.name == "all":
        figures["not_yet"] = sorted(LATER)
    if args.json:
        emit_json(figures)
    else:
        for key, value in figures.items():
            print(f"{key:28s} {value}")
    return 0
