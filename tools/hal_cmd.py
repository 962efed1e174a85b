"""`robot3 hal probe|toggle --hal NAME`: look at a HAL backend and exercise its outputs.

- `probe`: builds and opens the backend from the config (which puts every output in its safe
  state), prints what it declares and sees (`Hal.describe`: capabilities, and the backend's
  own: chip and lines, channels, nodes), reads every analog channel once, and closes it.
- `toggle`: energizes one valve at a time, each for `--on-s` (default 0.5 s) then off for as
  long, in valve order (`--valves 0,5,7` for some), so a person can watch or meter each one.
  It drives hardware, so it asks first (`--yes` skips the question; without a terminal it
  refuses unless given). Ctrl-C stops at once; every path out of it — the end, Ctrl-C, an
  error — leaves the outputs de-energized (`Hal.close`).

Neither is real-time: the clock is the real one, but nothing here needs a deadline.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from hal import create_hal
from hal.base import Hal
from llc.rtclock import RealTimeClock
from tools.common import config_from, report
from tools.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("action", choices=["probe", "toggle"])
    parser.add_argument("--hal", default=None, metavar="NAME", help="backend (default: llc.hal)")
    parser.add_argument("--valves", default=None, metavar="LIST",
                        help="toggle: these valves, e.g. 0,5,7 (default all)")
    parser.add_argument("--on-s", type=float, default=0.5, metavar="S",
                        help="toggle: seconds each valve is on, then off as long (default 0.5)")
    parser.add_argument("--yes", action="store_true", help="toggle: do not ask before energizing")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _valves(spec: str | None, count: int) -> list[int]:
    if spec is None:
        return list(range(count))
    try:
        valves = [int(v) for v in spec.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--valves {spec!r}: give valve numbers separated by commas") from None
    bad = [v for v in valves if not 0 <= v < count]
    if bad or not valves:
        raise UsageError(f"--valves {spec!r}: valves are 0..{count - 1}")
    return valves


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args, [f"llc.hal={args.hal}"] if args.hal else [])
    if not 0.01 <= args.on_s <= 60.0:
        raise UsageError(f"--on-s {args.on_s}: must be 0.01..60 s")
    hal = create_hal(cfg.llc.hal, cfg)
    valves = _valves(args.valves, hal.capabilities.digital_outputs)
    if args.action == "toggle" and not args.yes and not _confirm(hal, valves, args.on_s):
        print("robot3 hal toggle: not confirmed; nothing was energized", file=sys.stderr)
        return 1
    clock = RealTimeClock(cfg.llc.tick_hz)
    hal.open(clock)
    try:
        result = probe(hal) if args.action == "probe" else toggle(hal, valves, args.on_s, clock)
    finally:
        hal.close()  # de-energizes every output, on every way out
    report(result, args.json, print_result)
    return 0


def _confirm(hal: Hal, valves: list[int], on_s: float) -> bool:
    if not sys.stdin.isatty():
        raise UsageError("robot3 hal toggle energizes valves: confirm on a terminal, or pass --yes")
    answer = input(f"Energize {len(valves)} valve(s) of the {hal.name} backend one at a time, "
                   f"{on_s:g} s each? Air supply and robot clear? [y/N] ")
    return answer.strip().lower() in ("y", "yes")


PROBE_TICK = 0  # the reads are the first tick's: tick -1 means a safe-state write, and a
# simulated backend (sim, rig) refuses a read before the tick its plant is at


def probe(hal: Hal) -> dict[str, Any]:
    caps = hal.capabilities
    counts = [0] * caps.analog_channels
    channels = list(range(caps.analog_channels))
    per_slot = max(1, caps.max_channels_per_slot)
    for start in range(0, len(channels), per_slot):  # in slots the backend can sample
        hal.read_channels(PROBE_TICK, channels[start:start + per_slot], counts)
    return {"action": "probe", **hal.describe(), "counts": counts}


def toggle(hal: Hal, valves: list[int], on_s: float, clock: RealTimeClock) -> dict[str, Any]:
    done = []
    t0 = time.monotonic()
    for k, v in enumerate(valves):  # tick numbers count the writes (-1 means a safe-state write)
        hal.write_outputs(2 * k, 1 << v)
        time.sleep(on_s)
        hal.write_outputs(2 * k + 1, 0)
        time.sleep(on_s)
        done.append(v)
        print(f"  valve {v:2d}: on {on_s:g} s, off", file=sys.stderr)
    return {"action": "toggle", "backend": hal.name, "valves": done, "on_s": on_s,
            "wall_s": time.monotonic() - t0, "writes": hal.writes}


def print_result(r: dict[str, Any]) -> None:
    if r["action"] == "toggle":
        print(f"robot3 hal toggle: {r['backend']}: {len(r['valves'])} valve(s) toggled in "
              f"{r['wall_s']:.1f} s; outputs de-energized")
        return
    lines = [f"robot3 hal probe: {r['backend']}"]
    lines += [f"  {k}: {v}" for k, v in r.items() if k not in ("action", "backend", "counts")]
    counts = r["counts"]
    lines.append(f"  analog channels read once: {len(counts)}" + (f" -> {counts}" if counts else ""))
    print("\n".join(lines))
