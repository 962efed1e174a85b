"""`robot3 sim`: the LLC against a simulated plant on one machine.

Until the robot simulator (issue 4), the HLC (issue 7) and the link (issue 3) land, this
runs the real scheduler core against the `bench` HAL (the seed's Figure 37 test bench, one
per joint), commanded open-loop: the default scenario sweeps every valve's duty; scenario
`open-loop` plays a `--duty-file`. `--speed max` or a FACTOR runs on the virtual clock
(deterministic); `--speed realtime` runs on the real-time clock. Ctrl-C ends it cleanly.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import dataclass
from types import FrameType

from config import Robot3Config
from hal import create_hal
from llc.clock import Clock, VirtualClock
from llc.dutyfile import DutyFileError, read_duty_file
from llc.frames import FrameRecord
from llc.laws import ControlLaw, DutySchedule, TriangleSweep
from llc.rtclock import RealTimeClock
from llc.rtsetup import RealtimeSetup, StepResult
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from tools.common import config_from, emit_json
from tools.errors import UsageError

SCENARIOS_LATER = {"stand", "shove", "payload", "airwalk", "walk"}
DEFAULT_DURATION_S = 10.0


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("--scenario", default="sweep",
                        help="sweep (default: open-loop duty sweep on the bench) or open-loop "
                             "(needs --duty-file); stand/shove/payload/airwalk/walk arrive with "
                             "the HLC")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help=f"simulated seconds (default {DEFAULT_DURATION_S:g})")
    parser.add_argument("--speed", default="realtime",
                        help="realtime (default), max, or a factor of real time such as 4")
    parser.add_argument("--log", metavar="PATH", default=None, help="run directory (issue 5)")
    parser.add_argument("--duty-file", metavar="CSV", default=None,
                        help="open-loop duties per PWM period (scenario open-loop)")
    parser.add_argument("--hal", default=None, help="HAL backend (default: llc.hal from config)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


@dataclass(frozen=True)
class Speed:
    realtime: bool
    factor: float | None  # None: as fast as possible

    @staticmethod
    def parse(text: str) -> Speed:
        if text == "realtime":
            return Speed(True, 1.0)
        if text == "max":
            return Speed(False, None)
        try:
            factor = float(text)
        except ValueError:
            raise UsageError(f"--speed {text!r}: expected realtime, max or a number") from None
        if not factor > 0 or factor == float("inf"):
            raise UsageError(f"--speed {text!r}: the factor must be a positive number")
        return Speed(False, factor)


def build_law(args: argparse.Namespace, cfg: Robot3Config) -> ControlLaw:
    valve_of_joint = [(j.extensor_valve, j.flexor_valve) for j in cfg.robot.joints]
    if args.scenario == "open-loop":
        if args.duty_file is None:
            raise UsageError("scenario open-loop needs --duty-file CSV")
        try:
            rows = read_duty_file(args.duty_file, cfg.robot.valves)
        except DutyFileError as exc:
            raise UsageError(str(exc)) from None
        return DutySchedule([(r.period, r.duties) for r in rows], valve_of_joint)
    if args.duty_file is not None:
        raise UsageError("--duty-file goes with --scenario open-loop")
    if args.scenario == "sweep":
        return TriangleSweep(len(cfg.robot.joints), cfg.llc.pwm_hz)
    if args.scenario in SCENARIOS_LATER:
        raise UsageError(f"scenario {args.scenario!r} needs the HLC, which arrives with issue 7")
    raise UsageError(f"unknown scenario {args.scenario!r}")


class FrameTally:
    """What the summary reports, gathered frame by frame outside the tick."""

    def __init__(self, valves: int) -> None:
        self.frames = 0
        self.samples = 0
        self.edges = 0
        self.energized_ticks = 0
        self._last_mask = 0
        self._valves = valves

    def __call__(self, frame: FrameRecord) -> None:
        self.frames += 1
        self.samples += frame.samples
        last = self._last_mask
        for mask in frame.valve_mask:
            if mask != last:
                self.edges += (mask ^ last).bit_count()
                last = mask
            self.energized_ticks += mask.bit_count()
        self._last_mask = last


def run(args: argparse.Namespace) -> int:
    speed = Speed.parse(args.speed)
    if args.log is not None:
        raise UsageError("--log: MCAP logging arrives with issue 5")
    duration = DEFAULT_DURATION_S if args.duration is None else args.duration
    if not 0 < duration <= 7 * 24 * 3600:
        raise UsageError(f"--duration {duration}: must be > 0 s and at most a week")
    overrides = [f"llc.hal={args.hal}"] if args.hal else []
    cfg = config_from(args, overrides)
    law = build_law(args, cfg)
    sched = TickScheduler.from_config(cfg, law)
    hal = create_hal(cfg.llc.hal, cfg)
    clock: Clock
    if speed.realtime:
        clock = RealTimeClock(cfg.llc.tick_hz, cfg.realtime.spin_s)
    else:
        clock = VirtualClock(cfg.llc.tick_hz)
    loop = TickLoop(sched, hal, clock)
    tally = FrameTally(cfg.robot.valves)
    ticks = round(duration * cfg.llc.tick_hz)
    n = cfg.llc.ticks_per_period
    status = sys.stderr.isatty() and not args.json

    def on_sigint(signum: int, frame: FrameType | None) -> None:
        loop.request_stop()

    previous = signal.signal(signal.SIGINT, on_sigint)
    # On the real-time clock the sim is the LLC's tick loop, so it gets the LLC's setup.
    setup = RealtimeSetup(cfg.realtime, clock.tick_ns) if speed.realtime else None
    steps: list[StepResult] = []
    hal.open(clock)
    wall0 = time.perf_counter()
    try:
        if setup is not None:
            steps = setup.apply()
        clock.start()
        chunk = n * cfg.llc.pwm_hz  # one simulated second per chunk
        done = 0
        while done < ticks and not loop.stop_requested:
            result = loop.run(min(chunk, ticks - done), consume=tally)
            done += result.ticks
            if speed.factor is not None and not speed.realtime:
                ahead = done / cfg.llc.tick_hz / speed.factor - (time.perf_counter() - wall0)
                if ahead > 0:
                    time.sleep(ahead)
            if status:
                sim_s = done / cfg.llc.tick_hz
                sys.stderr.write(f"\r  sim {sim_s:7.2f} s  frames {tally.frames}  "
                                 f"valve edges {tally.edges}  ")
                sys.stderr.flush()
    finally:
        if setup is not None:
            setup.restore()
        hal.close()
        signal.signal(signal.SIGINT, previous)
        if status:
            sys.stderr.write("\n")
    wall = time.perf_counter() - wall0
    summary = {
        "scenario": args.scenario,
        "hal": cfg.llc.hal,
        "pulse_scheme": cfg.llc.pulse_scheme,
        "speed": args.speed,
        "interrupted": loop.stop_requested,
        "sim_seconds": done / cfg.llc.tick_hz,
        "wall_seconds": wall,
        "realtime_factor": (done / cfg.llc.tick_hz) / wall if wall > 0 else None,
        "ticks": done,
        "frames": tally.frames,
        "samples": tally.samples,
        "valve_edges": tally.edges,
        "mean_energized_valves": tally.energized_ticks / done if done else 0.0,
        "law_runs": sched.counters.law_runs,
        "bad_duty": sched.counters.bad_duty,
        "clamped_duty": sched.counters.clamped_duty,
        "law_errors": sched.counters.law_errors,
        "frames_dropped": sched.frames.dropped,
        "overruns": loop.histogram.overruns,
        "late_max_us": loop.histogram.max_ns / 1000.0,
        "valves_safe_at_end": hal.last_mask == 0,
        "rt": {step.name: step.applied for step in steps},
    }
    if args.json:
        emit_json(summary)
    else:
        print_summary(summary)
    return 0


def print_summary(s: dict[str, object]) -> None:
    lines = [
        f"robot3 sim: scenario {s['scenario']} on the {s['hal']} HAL, {s['pulse_scheme']} PWM, "
        f"speed {s['speed']}{' (interrupted)' if s['interrupted'] else ''}",
        f"  simulated {s['sim_seconds']:.3f} s in {s['wall_seconds']:.3f} s wall "
        f"({s['realtime_factor']:.2f}x real time)",
        f"  {s['ticks']} ticks, {s['frames']} frames, {s['samples']} samples, "
        f"{s['valve_edges']} valve edges, {s['mean_energized_valves']:.1f} valves energized on average",
        f"  control law runs {s['law_runs']}, bad duties {s['bad_duty']}, clamped {s['clamped_duty']}, "
        f"law errors {s['law_errors']}, frames dropped {s['frames_dropped']}",
        f"  overruns {s['overruns']}, worst lateness {s['late_max_us']:.1f} us; "
        f"valves safe at end: {'yes' if s['valves_safe_at_end'] else 'NO'}",
    ]
    print("\n".join(lines))
