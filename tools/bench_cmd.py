"""`robot3 bench NAME`: benchmarks that print figures (never pass/fail tests).

Figures are medians of repeated runs in one process, with the machine named, because these
machines are noisy. `--json` prints one object: the figures by name.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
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
                        help="simulated seconds per repeat (bench sim: default 10; bench protocol "
                        "runs the posture loop for at least 10; bench logger: default 60)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats; the median is reported")
    parser.add_argument("--minutes", type=float, default=10.0,
                        help="bench soak: minutes of walking on the wall clock (default 10)")
    parser.add_argument("--baseline-seconds", type=float, default=30.0, metavar="S",
                        help="bench soak: seconds of the bare-clock baseline, half just before the walk and "
                        "half just after (default 30)")
    parser.add_argument("--two-hosts", action="store_true",
                        help="bench soak: the LLC and the HLC in two network namespaces over TCP with "
                        "authentication, the two-host shape (root and iproute2)")
    parser.add_argument("--log", metavar="DIR", default=None,
                        help="bench soak: keep the walk's logs (llc.mcap, hlc.mcap, sim.mcap) in DIR, "
                        "which must not exist yet (default: a temporary folder, removed)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


BENCHES: dict[str, Callable[[Robot3Config, argparse.Namespace], dict[str, Any]]] = {
    "sim": lambda cfg, args: _bench_sim(cfg, args),
    "protocol": lambda cfg, args: _bench_protocol(cfg, args),
    "logger": lambda cfg, args: _bench_logger(cfg, args),
    "control": lambda cfg, args: _bench_control(cfg, args),
    "hlc": lambda cfg, args: _bench_hlc(cfg, args),
    "gpiod": lambda cfg, args: _bench_gpiod(cfg, args),
    "faults": lambda cfg, args: _bench_faults(cfg, args),
    "soak": lambda cfg, args: _bench_soak(cfg, args),
}
# minutes on the wall clock each: run by name only, never by `bench all`
NOT_IN_ALL = frozenset({"soak"})


def summary() -> str:
    """The command's one-line help (`robot3 --help`), from the table: a new bench appears in it."""
    return f"benchmarks ({', '.join(BENCHES)}, all but {', '.join(sorted(NOT_IN_ALL))})"


def _bench_sim(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from hlc.posture_scenarios import scenario_overrides
    from tools.bench_sim import bench_sim

    # each scenario on the config `robot3 sim` gives it: the user's, with what the scenario needs
    return bench_sim(lambda name: config_from(args, list(scenario_overrides(name))),
                     args.seconds if args.seconds_given else 10.0, args.repeats)


def _bench_soak(cfg: Robot3Config, args: argparse.Namespace) -> dict[str, Any]:
    from tools.bench_soak import bench_soak

    if not (0 < args.minutes <= 24 * 60 and 0 < args.baseline_seconds <= 3600):
        raise UsageError(f"--minutes {args.minutes:g} must be > 0 and at most a day, --baseline-seconds "
                         f"{args.baseline_seconds:g} > 0 and at most an hour")
    if args.log is not None and Path(args.log).exists():
        raise UsageError(f"--log {args.log}: exists already (the soak writes a new run directory)")
    from tools.netns import NamespacesUnavailable

    try:
        return bench_soak(cfg, args.config, args.overrides, args.minutes, args.baseline_seconds,
                          two_hosts=args.two_hosts, keep_log=None if args.log is None else Path(args.log))
    except NamespacesUnavailable as exc:
        raise UsageError(f"--two-hosts: {exc}") from None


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
    names = sorted(set(BENCHES) - NOT_IN_ALL) if args.name == "all" else [args.name]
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
