"""`robot3 replay RUN --into llc|hlc`: play a recorded run back into a fresh LLC or HLC.

`--into llc` re-runs the LLC on the run's recorded samples and commands in virtual time and
reports every tick whose valve mask differs from the recording (`replay.llc`).
`--into hlc` feeds the run's sensor stream to a fresh HLC and reports where its decisions
differ (`replay.hlc`), as fast as possible or at `--rate`, over a `--start/--until`
window, repeated with `--loop`; on a terminal, space pauses and resumes, `s` steps one period
while paused, `q` quits. Exit 0 when nothing differs, 1 when something does.

Imports stay inside `run`: the parser imports every command module.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TextIO

from tools.common import parse_factor
from tools.errors import UsageError

if TYPE_CHECKING:
    from replay.hlc import HlcStep


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("run", metavar="RUN", help="a run directory (llc.mcap, hlc.mcap)")
    parser.add_argument("--into", choices=("llc", "hlc"), required=True,
                        help="llc: re-run the LLC on the recorded inputs; hlc: feed the sensor "
                             "stream to a fresh HLC")
    parser.add_argument("--rate", default="max", metavar="FACTOR|max",
                        help="hlc: max (default) as fast as possible, or a factor of the recorded pace")
    parser.add_argument("--start", type=float, default=None, metavar="S",
                        help="hlc: compare from S seconds after the run's start")
    parser.add_argument("--until", type=float, default=None, metavar="S",
                        help="hlc: stop S seconds after the run's start")
    parser.add_argument("--loop", action="store_true", help="hlc: repeat until Ctrl-C (or q)")
    parser.add_argument("--duty-file", metavar="CSV", default=None,
                        help="hlc: the duty file of a run of scenario open-loop (it is not in the log)")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")


# ---- keyboard control ------------------------------------------------------------------------
@dataclass
class KeyControl:
    """Pause, single-step and quit, from key presses: pure, so it is tested without a terminal."""

    paused: bool = False
    quit: bool = False
    steps: int = 0  # single steps granted while paused

    def feed(self, keys: str) -> None:
        for key in keys:
            if key == " ":
                self.paused = not self.paused
                self.steps = 0
            elif key in "sS" and self.paused:
                self.steps += 1
            elif key in "qQ":
                self.quit = True

    def take_step(self) -> bool:
        """May the next period run now? (Uses up a single step while paused.)"""
        if self.quit:
            return False
        if not self.paused:
            return True
        if self.steps:
            self.steps -= 1
            return True
        return False


class KeyReader:
    """Non-blocking reads of a terminal in cbreak mode."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def read(self, timeout_s: float) -> str:
        import select

        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
        if not ready:
            return ""
        return os.read(self.fd, 64).decode(errors="ignore")


@contextlib.contextmanager
def keyboard(stream: TextIO) -> Iterator[KeyReader | None]:
    """cbreak mode on a terminal stdin for the duration, restored however the block ends;
    None when stdin is not a terminal (then the replay just runs)."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        yield None
        return
    if not os.isatty(fd):
        yield None
        return
    import termios
    import tty

    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield KeyReader(fd)
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


class Pacer:
    """The `before` hook of an HLC pass: holds the rate and obeys the keys. The pace restarts
    from the recording's time after a pause, so resuming never rushes to catch up."""

    WAIT_S = 0.2  # longest wait for a key while paused

    def __init__(self, factor: float | None, keys: KeyControl, reader: KeyReader | None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.factor = factor
        self.keys = keys
        self.reader = reader
        self.clock = clock
        self._ref: tuple[float, int] | None = None  # (wall s, recorded ns) of the pace's origin

    def __call__(self, index: int, step: HlcStep) -> bool:
        keys, reader = self.keys, self.reader
        if reader is not None:
            keys.feed(reader.read(0.0))
            while not keys.take_step():
                if keys.quit:
                    return False
                keys.feed(reader.read(self.WAIT_S))
                self._ref = None
            if keys.paused:  # a single step: the pace has no meaning
                self._ref = None
                return True
        if self.factor is None:
            return True
        now = self.clock()
        if self._ref is None:
            self._ref = (now, step.time_ns)
            return True
        due = self._ref[0] + (step.time_ns - self._ref[1]) / 1e9 / self.factor
        while now < due:
            if reader is not None:
                got = reader.read(due - now)
                if got:
                    keys.feed(got)
                    if keys.quit or keys.paused:
                        self._ref = None
                        return self(index, step)
            else:
                time.sleep(due - now)
            now = self.clock()
        return True


def parse_rate(text: str) -> float | None:
    return None if text == "max" else parse_factor("--rate", text)


# ---- the command -------------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    from replay.run import ReplayError

    if args.config is not None:
        raise UsageError("--config: a replay runs the config the run recorded; change it with --set")
    try:
        if args.into == "llc":
            return _run_llc(args)
        return _run_hlc(args)
    except ReplayError as exc:
        raise UsageError(str(exc)) from None


def _run_llc(args: argparse.Namespace) -> int:
    from replay.llc import replay_llc
    from replay.run import open_process
    from tools.progress import ProgressBar

    used = [opt for opt, on in (("--rate", args.rate != "max"), ("--start", args.start is not None),
                                ("--until", args.until is not None), ("--loop", args.loop),
                                ("--duty-file", args.duty_file is not None)) if on]
    if used:
        raise UsageError(f"{', '.join(used)}: only with --into hlc")
    log = open_process(args.run, "llc", args.overrides)
    bar = ProgressBar("replay llc")
    try:
        result = replay_llc(log, progress=bar)
    finally:
        bar.close()
    result["overrides"] = list(args.overrides)
    _report(result, args.json, _print_llc)
    return 1 if result["differences"] else 0


def _run_hlc(args: argparse.Namespace) -> int:
    from replay.hlc import load_hlc, replay_hlc, report
    from replay.run import open_process
    from tools.hlc_cmd import build_scenario
    from tools.progress import ProgressBar

    factor = parse_rate(args.rate)
    if args.start is not None and args.until is not None and args.until <= args.start:
        raise UsageError("--until must be after --start")
    rec = load_hlc(open_process(args.run, "hlc", args.overrides))
    if rec.scenario == "open-loop" and args.duty_file is None:
        raise UsageError("the run's scenario is open-loop, and its duty file is not in the log: "
                         "give it with --duty-file CSV")
    if rec.scenario != "open-loop" and args.duty_file is not None:
        raise UsageError(f"--duty-file: the run's scenario is {rec.scenario}, not open-loop")
    build_scenario(rec.scenario, args.duty_file, rec.cfg)  # every problem found before the first pass
    keys = KeyControl()
    passes, stopped = 0, False
    comparison = None
    with keyboard(sys.stdin) as reader:
        pacer = Pacer(factor, keys, reader)
        try:
            while True:
                bar = ProgressBar(f"replay hlc{f' pass {passes + 1}' if args.loop else ''}")
                try:
                    comparison, stopped = replay_hlc(
                        rec, build_scenario(rec.scenario, args.duty_file, rec.cfg), start_s=args.start,
                        until_s=args.until, before=pacer, progress=bar)
                finally:
                    bar.close()
                passes += 1
                if stopped or not args.loop:
                    break
        except KeyboardInterrupt:
            if not args.loop:
                raise
            stopped = True  # Ctrl-C is how a loop ends: report the last complete pass
    if comparison is None:
        raise UsageError("stopped before the first pass began")
    result = report(rec, args.run, comparison, passes=passes, stopped=stopped)
    result["overrides"] = list(args.overrides)
    _report(result, args.json, _print_hlc)
    return 1 if comparison.differences else 0


def _report(result: dict[str, Any], as_json: bool, for_a_person: Callable[[dict[str, Any]], None]) -> None:
    from tools.common import report

    report(result, as_json, for_a_person)


def _print_llc(r: dict[str, Any]) -> None:
    lines = [f"robot3 replay: {r['run']} into the LLC ({r['source']} run, {r['pulse_scheme']} PWM): "
             f"{r['periods']} periods, {r['ticks_compared']} ticks compared, "
             f"{r['command_frames_fed']} command frames fed"]
    for key, what in (("link", "link check (recorded commands through a fresh LlcLink)"),
                      ("duties", "duties check (recorded /llc/joints duties as the law)")):
        c = r[key]
        lines.append(f"  {what}: {c['ticks_differing']} ticks differ in {c['frames_differing']} of "
                     f"{c['frames_compared']} frames; commanded duties differ in "
                     f"{c['duty_frames_differing']}")
        for d in c["first_differences"]:
            valves = ", ".join(f"{v} ({n})" for v, n in zip(d["valves"], d["valve_names"], strict=True))
            lines.append(f"    tick {d['tick']}: recorded {d['recorded']}, replayed {d['replayed']}, "
                         f"valves {valves}")
    sent = r["link"]["sent"]
    lines.append(f"  frames the LLC sent: {sent['differences']} of {sent['frames_compared']} differ "
                 f"(headers only: {sent['header_differences']}; not in the exit status)")
    for d in sent["first_differences"][:3]:
        where = f", {d['field']}: {d['recorded_value']} -> {d['replayed_value']}" if "field" in d else ""
        lines.append(f"    period {d['period']} frame {d['frame']}: recorded {d['recorded']}, "
                     f"replayed {d['replayed']}{where}")
    if r["frames_without_duties"]:
        lines.append(f"  {r['frames_without_duties']} frames had no /llc/joints record "
                     "(not in the duties check)")
    lines.append("  no difference" if not r["differences"] else f"  {r['differences']} differences")
    print("\n".join(lines))


def _print_hlc(r: dict[str, Any]) -> None:
    passes = f", {r['passes']} passes" if r["passes"] > 1 else ""
    lines = [f"robot3 replay: {r['run']} into the HLC ({r['source']} run, scenario {r['scenario']}): "
             f"{r['steps_compared']} of {r['steps_recorded']} steps compared"
             f"{passes}{' (stopped)' if r['stopped'] else ''}",
             f"  {r['differences']} frames differ in {r['steps_differing']} steps; headers only: "
             f"{r['header_differences']}; HELLO session id only: {r['session_id_differences']}"]
    for d in r["first_differences"]:
        where = f", {d['field']}: {d['recorded_value']} -> {d['replayed_value']}" if "field" in d else ""
        lines.append(f"    period {d['period']} frame {d['frame']}: recorded {d['recorded']}, "
                     f"replayed {d['replayed']}{where}")
    print("\n".join(lines))
