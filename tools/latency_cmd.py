"""`robot3 latency-test`: the LLC's ticks on the real-time clock, and how late they start.

By default it measures the deployed LLC (`tools.latency_deployed`): the daemon with its law,
link thread and log, carrying a session with the HLC daemon at the real rates; the pinned
`--json` keys are that run's. `--scheduler-only` measures the scheduler alone, in this
process: `TickLoop` with the full 48-valve frame (every valve at 50 % duty, so every valve
switches twice per PWM period) against the HAL named by `--hal`, on `RealTimeClock` with the
`[realtime]` settings applied by `llc.rtsetup`, no link and no log. Lateness is how long after
its absolute deadline each tick started; the person-readable output is a histogram in the
manner of LinuxCNC's latency-test, `--json` gives one object with the contract keys. `--baseline`
adds the bare clock, as long, under the same settings. Ctrl-C ends the run at the next frame
boundary, outputs safe; the ticks run so far are reported.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

from config.schema import Robot3Config
from hal import backend_class, create_hal
from hal.base import Hal
from hal.null import NullHal
from hal.paired import PairedHal
from llc.frames import FrameRecord
from llc.latency import LATE_EDGES_US, LatencyHistogram
from llc.laws import ConstantDuty
from llc.rtclock import RealTimeClock
from llc.rtsetup import RealtimeSetup, StepResult
from llc.runner import RunResult, TickLoop
from llc.scheduler import TickScheduler
from tools.common import config_from, emit_json, machine
from tools.errors import UsageError

DUTY_PERCENT = 50.0


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("--seconds", type=float, default=10.0, metavar="N",
                        help="how long to run (default 10)")
    parser.add_argument("--hal", default="null", metavar="NAME",
                        help="the I/O backend to tick against (default null)")
    parser.add_argument("--mlock", action="store_true",
                        help="also mlockall() the process (needs CAP_IPC_LOCK)")
    parser.add_argument("--baseline", action="store_true",
                        help="also run the bare clock (no scheduler, no HAL) as long, under the "
                        "same settings: the machine's own lateness, for comparison")
    parser.add_argument("--scheduler-only", action="store_true",
                        help="the scheduler alone in this process (a constant law, no link, no log) "
                        "instead of the deployed LLC daemon with its session")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _discard(frame: FrameRecord) -> None:
    """The frame consumer: nothing to do, the loop releases the record right after."""


def run(args: argparse.Namespace) -> int:
    if not (args.seconds > 0 and math.isfinite(args.seconds)):
        raise UsageError(f"--seconds must be > 0, got {args.seconds}")
    if args.scheduler_only:
        return run_scheduler_only(args)
    return run_deployed(args)


def run_deployed(args: argparse.Namespace) -> int:
    from tools.latency_deployed import ratio_to_baseline
    from tools.latency_deployed import run_deployed as deployed
    from tools.sim_cmd import DaemonFailed

    cfg = config_from(args, [f"llc.hal={args.hal}"])
    backend_class(args.hal)  # an unknown backend, or one whose package is missing: refused here
    try:
        report = deployed(args, cfg)
    except DaemonFailed as exc:
        print(f"robot3 latency-test: {exc}", file=sys.stderr)
        return 1
    if args.baseline and not report["stopped_early"]:
        report["baseline"] = baseline_run(cfg, args.seconds, args.mlock)
        report["overrun_ratio_to_baseline"] = ratio_to_baseline(report, report["baseline"])
    report["machine"] = machine()
    if args.json:
        emit_json(report)
    else:
        _print_deployed(report)
    return 130 if report["stopped_early"] else 0


def baseline_run(cfg: Robot3Config, seconds: float, mlock: bool = False) -> dict[str, Any]:
    """The bare clock for `seconds` under the LLC's `[realtime]` settings, applied and undone
    here (the deployed run's and `robot3 bench soak`'s baseline, beside daemons that ran in
    processes of their own)."""
    clock = RealTimeClock(cfg.llc.tick_hz, cfg.realtime.spin_s)
    ticks = max(1, round(seconds * cfg.llc.tick_hz))
    setup = RealtimeSetup(cfg.realtime, clock.tick_ns, mlock=mlock)
    steps = setup.apply()
    try:
        hist, skipped = bare_clock(clock, ticks, lambda: False, cfg.llc.late_skip_ticks)
    finally:
        setup.restore()
    figures = lateness(hist)
    figures["ticks"] = ticks  # the ticks it ran through; a stall's are skipped, as in the LLC
    figures["skipped_ticks"] = skipped
    figures["overrun_fraction"] = figures["overruns"] / ticks
    figures["skipped_fraction"] = skipped / ticks
    figures["rt"] = {step.name: step.applied for step in steps}
    return figures


def run_scheduler_only(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    tick_hz = cfg.llc.tick_hz
    ticks = max(1, round(args.seconds * tick_hz))
    law = ConstantDuty.uniform(len(cfg.robot.joints), DUTY_PERCENT, DUTY_PERCENT)
    sched = TickScheduler.from_config(cfg, law)
    hal, completed = complete_with_null(create_hal(args.hal, cfg), cfg)
    clock = RealTimeClock(tick_hz, cfg.realtime.spin_s)
    # refuses a schedule the HAL cannot run; skips a stall's ticks as the LLC does
    loop = TickLoop(sched, hal, clock, late_skip_ticks=cfg.llc.late_skip_ticks)
    setup = RealtimeSetup(cfg.realtime, clock.tick_ns, mlock=args.mlock)

    def on_sigint(signum: int, frame: FrameType | None) -> None:
        loop.request_stop()
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C aborts

    previous = signal.signal(signal.SIGINT, on_sigint)
    hal.open(clock)
    try:
        steps = setup.apply()
        try:
            clock.start()
            wall = time.perf_counter()
            result = loop.run(ticks, consume=_discard)
            wall = time.perf_counter() - wall
            baseline = None
            if args.baseline and not result.stopped_early:
                baseline = bare_clock(RealTimeClock(tick_hz, cfg.realtime.spin_s), ticks,
                                      lambda: loop.stop_requested, cfg.llc.late_skip_ticks)
        finally:
            setup.restore()
    finally:
        try:
            hal.close()
        finally:
            signal.signal(signal.SIGINT, previous)

    report = _report(args.hal, cfg.llc.pulse_scheme, result, clock, steps, wall, sched)
    report["null_side"] = completed
    if baseline is not None:
        hist, skipped = baseline
        report["baseline"] = {**lateness(hist), "ticks": hist.count + skipped, "skipped_ticks": skipped}
    if args.json:
        emit_json(report)
    else:
        _print_human(report, result.histogram, steps)
    return 130 if result.stopped_early else 0


def complete_with_null(hal: Hal, cfg: Robot3Config) -> tuple[Hal, str | None]:
    """A backend with outputs only (gpiod) or inputs only (spidev) paired with the null backend
    for the side it lacks (`hal.paired`), so the loop runs and times what the backend does:
    (the HAL to run, "inputs" / "outputs" for the side the null backend stands in, or None)."""
    caps = hal.capabilities
    null = NullHal(cfg.robot.adc.channels, cfg.robot.adc.bits, cfg.robot.valves)
    if caps.analog_channels == 0 and caps.digital_outputs > 0:
        return PairedHal(null, hal), "inputs"
    if caps.digital_outputs == 0 and caps.analog_channels > 0:
        return PairedHal(hal, null), "outputs"
    return hal, None


def bare_clock(clock: RealTimeClock, ticks: int, should_stop: Callable[[], bool],
               late_skip_ticks: int = 0) -> tuple[LatencyHistogram, int]:
    """The same clock with nothing to do per tick: what the machine alone costs the loop
    (host preemption, interrupts). Stops early, as the loop does, once `should_stop()`. With
    `late_skip_ticks`, a stall skips to the current tick as the LLC's loop does (`llc.runner`),
    so the two count stalls alike: (the lateness histogram, ticks skipped)."""
    hist = LatencyHistogram(clock.tick_ns)
    record, wait, tick_ns = hist.record, clock.wait, clock.tick_ns
    skip_ns = late_skip_ticks * tick_ns if late_skip_ticks else 1 << 62
    skipped = 0
    clock.start()
    tick = 0
    while tick < ticks:
        late = wait(tick)
        record(late)
        if late >= skip_ns:
            jump = min(late // tick_ns, ticks - tick - 1)
            skipped += jump
            tick += jump
        if should_stop():
            break
        tick += 1
    return hist, skipped


def lateness(hist: LatencyHistogram) -> dict[str, Any]:
    s = hist.summary()
    return {
        "ticks": s.ticks,
        "late_p50_us": round(s.late_p50_us, 3),
        "late_p99_us": round(s.late_p99_us, 3),
        "late_p999_us": round(s.late_p999_us, 3),
        "late_max_us": round(s.late_max_us, 3),
        "overruns": s.overruns,
    }


def _report(hal_name: str, scheme: str, result: RunResult, clock: RealTimeClock,
            steps: list[StepResult], wall_s: float, sched: TickScheduler) -> dict[str, Any]:
    return {
        "tick_hz": clock.tick_hz,
        **lateness(result.histogram),
        "ticks": result.ticks,  # run or skipped: the histogram has a stall's lateness once
        "late_mean_us": round(result.histogram.mean_ns() * 1e-3, 3),
        "late_ticks": clock.late_ticks,
        "skipped_ticks": result.skipped_ticks,  # in stalls: the loop's skip policy (llc.late_skip_ticks)
        "skip_events": result.skip_events,
        "seconds": round(wall_s, 3),
        "stopped_early": result.stopped_early,
        "hal": hal_name,
        "pulse_scheme": scheme,
        "spin_us": round(clock.spin_ns * 1e-3, 3),
        "rt": {step.name: step.as_dict() for step in steps},
        "frames_dropped": sched.frames.dropped,
        "machine": machine(),
    }


def _print_human(report: dict[str, Any], hist: LatencyHistogram, steps: list[StepResult]) -> None:
    out = sys.stdout
    tick_us = 1e6 / report["tick_hz"]
    out.write(
        f"robot3 latency-test: {report['ticks']} ticks at {report['tick_hz']} Hz "
        f"({tick_us:g} us), hal {report['hal']}"
        f"{'' if report['null_side'] is None else ' (its missing ' + report['null_side'] + ' from null)'}, "
        f"{report['seconds']:.2f} s"
        f"{' (stopped by Ctrl-C)' if report['stopped_early'] else ''}\n\n"
    )
    out.write("real-time settings:\n")
    for step in steps:
        mark = "yes" if step.applied else "no "
        out.write(f"  {mark} {step.name:<13} {step.detail}\n")
    out.write(f"      spin          last {report['spin_us']:g} us before each deadline\n\n")

    _print_histogram(LATE_EDGES_US, hist.buckets_us(LATE_EDGES_US))
    total = max(1, hist.count)
    out.write(
        f"\n  p50 {report['late_p50_us']:.1f} us   p99 {report['late_p99_us']:.1f} us   "
        f"p99.9 {report['late_p999_us']:.1f} us   max {report['late_max_us']:.1f} us   "
        f"mean {report['late_mean_us']:.2f} us\n"
        f"  overruns (> {tick_us:g} us late): {report['overruns']}"
        f" ({report['overruns'] / total:.1e} of ticks)\n"
    )
    _print_baseline(report)
    out.flush()


def _print_histogram(edges: tuple[float, ...] | list[float], counts: list[int]) -> None:
    out = sys.stdout
    out.write("tick lateness (start after the absolute deadline):\n")
    total = max(1, sum(counts))
    lows = (0.0, *edges)
    peak = max(counts) or 1
    for index, n in enumerate(counts):
        low = lows[index]
        label = f">= {low:g} us" if index == len(edges) else f"{low:g} .. {edges[index]:g} us"
        bar = "#" * (0 if n == 0 else max(1, round(40 * math.log1p(n) / math.log1p(peak))))
        out.write(f"  {label:>16} {n:>10} {100.0 * n / total:8.4f} %  {bar}\n")


def _print_baseline(report: dict[str, Any]) -> None:
    if "baseline" not in report:
        return
    b = report["baseline"]
    sys.stdout.write(
        f"\n  bare clock, same settings, nothing per tick ({b['ticks']} ticks): p99 "
        f"{b['late_p99_us']:.1f} us   p99.9 {b['late_p999_us']:.1f} us   max "
        f"{b['late_max_us']:.1f} us   overruns {b['overruns']}\n"
    )
    if "overrun_ratio_to_baseline" in report:
        ratio = report["overrun_ratio_to_baseline"]
        sys.stdout.write(f"  overruns against the bare clock's: "
                         f"{'-- (the bare clock had none)' if ratio is None else f'{ratio:g} x'}\n")


def _print_deployed(report: dict[str, Any]) -> None:
    out = sys.stdout
    rt = ", ".join(f"{name} {'yes' if on else 'no'}" for name, on in report["rt"].items())
    out.write(
        f"robot3 latency-test: {report['ticks']} ticks at {report['tick_hz']} Hz, "
        f"{report['seconds']:.2f} s{' (stopped by Ctrl-C)' if report['stopped_early'] else ''}\n"
        f"  {report['workload']}\n  real-time settings: {rt}\n"
        f"  the session: {report['sensor_frames_sent_in_session']} sensor frames sent in it, "
        f"{report['frames_in']} frames in, watchdog trips {report['watchdog_trips']}, log "
        f"{report['log_mb']} MB\n\n")
    hist = report["late_histogram"]
    _print_histogram(hist["edges_us"], hist["counts"])
    ticks = max(1, report["ticks"])
    out.write(
        f"\n  p50 {report['late_p50_us']:.1f} us   p99 {report['late_p99_us']:.1f} us   "
        f"p99.9 {report['late_p999_us']:.1f} us   max {report['late_max_us']:.1f} us\n"
        f"  overruns (> {1e6 / report['tick_hz']:g} us late): {report['overruns']} "
        f"({report['overruns'] / ticks:.1e} of ticks), ticks skipped in stalls {report['skipped_ticks']}\n")
    _print_baseline(report)
    out.flush()
