"""`robot3 sim`: the LLC against a simulated plant on one machine.

`--speed realtime` (the default) runs the deployed shape: the LLC and the HLC daemons as two
processes (`robot3 llc`, `robot3 hlc`) joined by the link emulator's pty relay
(`python -m protocol.relay`) at `link.baud`, the LLC on the virtual Robot 3, which runs in a
third process as hardware would (`robot3 plant`, reached by the `plant` HAL over shared memory:
the LLC process runs what it runs on the robot; `--hal` picks another backend). The HLC
commands the scenario: `walk` (the default) stands the robot up from rest and walks it;
`stand`, `shove`, `payload`, `airwalk`, `turn`, `square`, `terrain` are the other posture
scenarios (the config they need, `hlc.posture_scenarios.scenario_overrides`, is set here for
both daemons);
`valve-sweep` sweeps every valve's duty open-loop; `open-loop` plays a `--duty-file`. On a terminal
the HLC's status line shows what the robot is doing. The summary combines both daemons' reports.
`--teleop` (scenario `teleop`, real-time speed only: a person drives on the wall clock) runs the
HLC with `--teleop`: it follows `/cmd_vel` on its live server (`--live`: port + 1) and the keys
this terminal forwards to its stdin (`KeyForwarder`).

`--speed max` or a FACTOR runs LLC, HLC, emulated line and plant in this process on the
virtual clock (`timeline.lockstep`, deterministic); a posture scenario's figures
(`hlc.figures`) are measured there. Ctrl-C ends either cleanly.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import select
import signal
import subprocess
import sys
import termios
import time
import tty
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from config import Robot3Config
from hlc.figures import Judge
from hlc.judges import judge_for
from hlc.posture_scenarios import POSTURE_SCENARIOS, TELEOP, PostureScenario, scenario_overrides
from hlc.scenarios import Scenario
from llc.frames import FrameRecord
from timeline.lockstep import run_lockstep
from timeline.lockstep import summary as lockstep_summary
from tools.common import add_live_arguments, check_log_dir, config_from, parse_factor, report
from tools.errors import UsageError
from tools.hlc_cmd import STATUS_PREFIX, build_scenario, scenario_name
from tools.netns import TwoHosts

DEFAULT_DURATION_S = 20.0  # the default scenario: 3 s to stand up, then 17 s of walking
RELAY_START_S = 10.0  # for the relay's first line (the pty paths)
TWO_HOSTS_PORT = 5556  # the LLC's TCP port in the two-host shape (its namespace is the run's own)
MARGIN_S = 30.0  # for the LLC's start-up and summary beyond --duration; for the others to end after it
PORT_OPEN_S = 10.0  # for the HLC to have its port open before the LLC starts
PLANT_START_S = 60.0  # for `robot3 plant` to serve: a fresh checkout compiles its kernels (~12 s)
PR_SET_PDEATHSIG = 1


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("--scenario", default=None,
                        help="walk (the default: stands up from rest, then walks), stand, shove, "
                             "payload, airwalk, turn, square, terrain (posture control, IK, gait; "
                             "turn/square/terrain: plans of velocity commands; their figures are "
                             "printed at the end), sweep (every valve's duty open-loop) or "
                             "open-loop (needs --duty-file)")
    parser.add_argument("--teleop", action="store_true",
                        help="scenario teleop (real-time speed only): stand up, then walk as /cmd_vel "
                             "on the HLC's live server (--live: port + 1; the Foxglove app's Teleop "
                             "panel) and this terminal's keys say")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help=f"simulated seconds (default {DEFAULT_DURATION_S:g})")
    parser.add_argument("--speed", default="realtime",
                        help="realtime (default), max, or a factor of real time such as 4")
    parser.add_argument("--log", metavar="PATH", default=None,
                        help="run directory: llc.mcap, hlc.mcap, sim.mcap")
    add_live_arguments(parser)
    parser.add_argument("--duty-file", metavar="CSV", default=None,
                        help="open-loop duties per PWM period (scenario open-loop)")
    parser.add_argument("--hal", default=None, help="HAL backend (default: llc.hal from config)")
    parser.add_argument("--byte-error-rate", type=float, default=0.0, metavar="P",
                        help="lockstep runs: corrupt each byte on the emulated line with probability P "
                        "(seeded), e.g. 1e-4")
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
        return Speed(False, parse_factor("--speed", text, ("realtime", "max")))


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
    name = scenario_name(args.scenario, args.teleop) if args.scenario or args.teleop else "walk"
    if name == TELEOP and not speed.realtime:
        raise UsageError(f"scenario {TELEOP} (--teleop) runs at real-time speed only: a person drives it on "
                         f"the wall clock, not --speed {args.speed}")
    args = argparse.Namespace(**{**vars(args), "scenario": name})
    log_dir = check_log_dir(args.log)
    duration = DEFAULT_DURATION_S if args.duration is None else args.duration
    if not 0 < duration <= 7 * 24 * 3600:
        raise UsageError(f"--duration {duration}: must be > 0 s and at most a week")
    if not 0.0 <= args.byte_error_rate < 1.0:
        raise UsageError(f"--byte-error-rate {args.byte_error_rate}: must be 0..<1")
    if args.byte_error_rate and speed.realtime:
        raise UsageError("--byte-error-rate is for lockstep runs (--speed max or a factor): a real-time run "
                         "uses the real line")
    overrides = [f"llc.hal={args.hal}"] if args.hal else []
    overrides += scenario_overrides(args.scenario)  # what the scenario needs, before the user's --set
    cfg = config_from(args, overrides)
    scenario = build_scenario(args.scenario, args.duty_file, cfg)  # checked before anything starts
    if speed.realtime:
        return run_two_processes(args, cfg, duration, log_dir)
    return run_in_lockstep(args, cfg, scenario, speed, duration, log_dir)


def run_in_lockstep(args: argparse.Namespace, cfg: Robot3Config, scenario: Scenario, speed: Speed,
                    duration: float, log_dir: Path | None = None) -> int:
    """LLC, HLC, emulated line and plant in one process on the virtual clock (`timeline.lockstep`)."""
    tally = FrameTally(cfg.robot.valves)
    status = sys.stderr.isatty() and not args.json
    stop = {"requested": False}
    wall0 = time.perf_counter()

    def on_sigint(signum: int, frame: FrameType | None) -> None:
        stop["requested"] = True

    def pace(periods: int) -> None:
        if speed.factor is not None:
            ahead = periods / cfg.llc.pwm_hz / speed.factor - (time.perf_counter() - wall0)
            if ahead > 0:
                time.sleep(ahead)
        if status and periods % (cfg.llc.pwm_hz // 4 or 1) == 0:
            sys.stderr.write(f"\r  sim {periods / cfg.llc.pwm_hz:7.2f} s  {status_line(scenario, tally)}  ")
            sys.stderr.flush()

    judge = (judge_for(scenario, math.ceil(duration * cfg.llc.pwm_hz) + 1)
             if isinstance(scenario, PostureScenario) and cfg.llc.hal == "sim" else None)
    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        result = run_lockstep(cfg, scenario, duration, consume=tally, pace=pace,
                              byte_error_rate=args.byte_error_rate,
                              should_stop=lambda: stop["requested"], log_dir=log_dir,
                              live_port=args.live_port if args.live else None,
                              observe=None if judge is None else judge.observe,
                              closing_note=None if judge is None else lambda: figures_note(judge))
    finally:
        signal.signal(signal.SIGINT, previous)
        if status:
            sys.stderr.write("\n")
    sched, hist = result.scheduler, result.loop.histogram
    summary = {
        "scenario": args.scenario,
        "hal": cfg.llc.hal,
        "pulse_scheme": cfg.llc.pulse_scheme,
        "speed": args.speed,
        "interrupted": stop["requested"],
        **lockstep_summary(result),
        "frames": tally.frames,
        "samples": tally.samples,
        "valve_edges": tally.edges,
        **({"log": str(log_dir)} if log_dir is not None else {}),
        "mean_energized_valves": tally.energized_ticks / result.ticks if result.ticks else 0.0,
        "bad_duty": sched.counters.bad_duty,
        "clamped_duty": sched.counters.clamped_duty,
        "law_errors": sched.counters.law_errors,
        "overruns": hist.overruns,
        "late_max_us": hist.max_ns / 1000.0,
        **({"figures": judge.figures()} if judge is not None else {}),
        # the run-time IK, and the foot targets it could not reach (this session's controller)
        **({"ik": {"runtime": cfg.hlc.ik.runtime, **scenario.controller.ik_misses.summary()}}
           if isinstance(scenario, PostureScenario) else {}),
    }
    report(summary, args.json, print_summary)
    return 0


def status_line(scenario: Scenario, tally: FrameTally) -> str:
    """The live line for a person: what the robot is doing (posture scenarios) or the I/O."""
    if isinstance(scenario, PostureScenario):
        return scenario.status()
    return f"frames {tally.frames}  valve edges {tally.edges}"


def figures_note(judge: Judge) -> str:
    return "figures: " + json.dumps(judge.figures(), sort_keys=True)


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
        f"  link: {s['sensor_frames_received']} of {s['sensor_frames_sent']} sensor frames received by "
        f"the HLC, handshakes {s['llc_handshakes']}, watchdog trips {s['watchdog_trips']}, "
        f"duty updates {s['duty_updates']}",
        f"  loop latency (sample to command taken): {_loop_latency(s)}",
        f"  valves safe at end: {'yes' if s['valves_safe_at_end'] else 'NO'}",
    ]
    pose = s.get("body_pose_end")
    if isinstance(pose, dict):
        lines.append(f"  body at end: x {pose['x']:+.3f} y {pose['y']:+.3f} z {pose['z']:.3f} m, "
                     f"roll {math.degrees(pose['roll']):+.1f} pitch {math.degrees(pose['pitch']):+.1f} "
                     f"yaw {math.degrees(pose['yaw']):+.1f} deg")
    ik = s.get("ik")
    if isinstance(ik, dict):
        where = ", ".join(f"{k} {v}" for k, v in {**ik["misses_by_leg"], **ik["misses_by_phase"]}.items())
        lines.append(f"  IK: {ik['runtime']}, {ik['misses']} foot targets missed"
                     + (f" ({where})" if where else ""))
    lines += recovery_lines(s.get("recoveries"))
    lines += figures_lines(s.get("figures"))
    print("\n".join(lines))


def recovery_lines(recoveries: object) -> list[str]:
    """Each re-entry of the scenario after a lost session, as the HLC noted it."""
    if not isinstance(recoveries, list):
        return []
    return [f"  recovery: {row['note']}" for row in recoveries if isinstance(row, dict)]


def figures_lines(figures: object) -> list[str]:
    """A scenario's figures for a person (both speeds: judged on the plant's truth)."""
    if not isinstance(figures, dict):
        return []
    reached = figures.get("reached")
    verdict = "not judged" if reached is None else "target reached" if reached else "target NOT reached"
    return [f"  scenario figures ({verdict}):",
            *(f"    {k}: {_short(v)}" for k, v in sorted(figures.items()) if k != "reached")]


def _loop_latency(s: dict[str, object]) -> str:
    p50, p99 = s.get("loop_latency_p50_ms"), s.get("loop_latency_p99_ms")
    if not isinstance(p50, float | int) or not isinstance(p99, float | int):
        return "no sensor-dependent command taken"
    return f"p50 {p50:.2f} ms, p99 {p99:.2f} ms; stale commands refused {s.get('stale_commands', 0)}"


def _short(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list | dict):
        return json.dumps(value, default=lambda v: round(v, 4) if isinstance(v, float) else v)[:400]
    return str(value)


# ---- --speed realtime: the two daemons through the pty relay ---------------------------------

class DaemonFailed(Exception):
    pass


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when this process dies, so a killed sim leaves no
    relay or daemon behind (Linux; elsewhere the daemons' --duration still ends them)."""
    with contextlib.suppress(Exception):
        from llc.rtsetup import prctl

        prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _spawn(argv: list[str], stdin: int | None = None) -> subprocess.Popen[str]:
    # Own session: a terminal's Ctrl-C reaches only this process, which forwards it once.
    return subprocess.Popen(argv, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_die_with_parent)


class KeyForwarder:
    """This terminal's keys to the teleop HLC's stdin (its keyboard reads a pipe as a terminal):
    the terminal in cbreak mode while it runs (keys as pressed, unechoed; Ctrl-C still a signal,
    so it still stops the run cleanly), restored on `close`. Without a terminal on stdin it does
    nothing and the HLC gets no stdin (`stdin`: DEVNULL)."""

    def __init__(self) -> None:
        fd = _stdin_fd()
        self.fd = fd if fd is not None and os.isatty(fd) else None
        self.stdin = subprocess.PIPE if self.fd is not None else subprocess.DEVNULL
        self.forwarded = 0
        self._saved: list[Any] | None = None
        self._to: int | None = None

    def start(self, proc: subprocess.Popen[str]) -> None:
        if self.fd is None or proc.stdin is None:
            return
        self._to = proc.stdin.fileno()
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd, termios.TCSANOW)

    def pump(self) -> None:
        """Forward what has been typed, without waiting."""
        if self.fd is None or self._to is None or not select.select([self.fd], [], [], 0.0)[0]:
            return
        keys = os.read(self.fd, 64)
        try:
            os.write(self._to, keys)
            self.forwarded += len(keys)
        except OSError:  # the HLC is gone (or ending): nothing more to tell it
            self._to = None

    def close(self) -> None:
        if self._saved is not None and self.fd is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None


def _stdin_fd() -> int | None:
    try:
        return sys.stdin.fileno()
    except (AttributeError, OSError, ValueError):
        return None


def _relay_ports(relay: subprocess.Popen[str]) -> tuple[str, str]:
    assert relay.stdout is not None
    ready, _, _ = select.select([relay.stdout], [], [], RELAY_START_S)
    line = relay.stdout.readline() if ready else ""
    try:
        ports = json.loads(line)
        return str(ports["a"]), str(ports["b"])
    except (ValueError, KeyError, TypeError):
        relay.kill()
        _, err = relay.communicate()
        last = (err.strip().splitlines() or ["no output"])[-1]
        raise DaemonFailed(f"the link relay did not start: {last}") from None


def _wait_serving(plant: subprocess.Popen[str]) -> None:
    """Until `robot3 plant` says it serves (its first line on stderr), or it died."""
    assert plant.stderr is not None
    ready, _, _ = select.select([plant.stderr], [], [], PLANT_START_S)
    line = plant.stderr.readline() if ready else ""
    if "serving" not in line:
        plant.kill()
        _, err = plant.communicate()
        last = (f"{line}{err}".strip().splitlines() or ["no output"])[-1]
        raise DaemonFailed(f"the plant process did not start: {last}")


def _wait_port_open(proc: subprocess.Popen[str], path: str) -> None:
    """Until `proc` holds `path` open (Linux: its /proc fd links), or it died, or PORT_OPEN_S.

    Opening a port flushes what the tty had buffered for it, so the sensor frames an LLC sends
    before the HLC has opened its side are lost; starting the LLC only then makes every frame
    of the run count. Without /proc, a fixed head start."""
    fd_dir = f"/proc/{proc.pid}/fd"
    if not os.path.isdir(fd_dir):
        time.sleep(1.0)
        return
    real = os.path.realpath(path)
    deadline = time.monotonic() + PORT_OPEN_S
    while proc.poll() is None and time.monotonic() < deadline:
        with contextlib.suppress(OSError):
            for fd in os.listdir(fd_dir):
                with contextlib.suppress(OSError):
                    if os.readlink(os.path.join(fd_dir, fd)) == real:
                        return
        time.sleep(0.01)


class StatusReader:
    """Reads the HLC daemon's stderr while it runs (so a chatty daemon never blocks on a full
    pipe): its `--status` lines go to this terminal as one live line, the rest is kept for the
    error report."""

    def __init__(self, proc: subprocess.Popen[str], show: bool) -> None:
        self.proc, self.show = proc, show
        self.other = ""
        self._partial = b""
        self._shown = False

    def poll(self, timeout_s: float) -> None:
        stream = self.proc.stderr
        if stream is None:
            time.sleep(timeout_s)
            return
        ready, _, _ = select.select([stream], [], [], timeout_s)
        if not ready:
            return
        chunk = os.read(stream.fileno(), 65536)
        if not chunk:
            time.sleep(timeout_s)  # closed: the daemon is ending
            return
        *lines, self._partial = (self._partial + chunk).split(b"\n")
        for raw in lines:
            line = raw.decode("utf-8", "replace")
            if line.startswith(STATUS_PREFIX):
                if self.show:
                    sys.stderr.write(f"\r  {line[len(STATUS_PREFIX):]}  ")
                    sys.stderr.flush()
                    self._shown = True
            else:
                self.other += line + "\n"

    def done(self) -> None:
        if self._shown:
            sys.stderr.write("\n")
            self._shown = False
        self.other += self._partial.decode("utf-8", "replace")
        self._partial = b""

    def rest(self, tail: str) -> str:
        """Everything but status lines, with `tail` (what was still in the pipe at the end)."""
        kept = [line for line in tail.splitlines(keepends=True) if not line.startswith(STATUS_PREFIX)]
        return self.other + "".join(kept)


def _report(name: str, proc: subprocess.Popen[str], out: str, err: str) -> dict[str, Any]:
    if proc.returncode != 0:
        last = (err.strip().splitlines() or ["no output"])[-1]
        raise DaemonFailed(f"the {name} daemon exited with {proc.returncode}: {last}")
    try:
        report = json.loads(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        raise DaemonFailed(f"the {name} daemon printed no JSON summary") from None
    if not isinstance(report, dict):
        raise DaemonFailed(f"the {name} daemon printed no JSON summary")
    return report


def _stop(proc: subprocess.Popen[str], sig: int = signal.SIGTERM, wait_s: float = 5.0) -> tuple[str, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.communicate(timeout=wait_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def run_two_processes(args: argparse.Namespace, cfg: Robot3Config, duration: float,
                      log_dir: Path | None = None) -> int:
    """`robot3 sim` at real-time speed: `realtime_run`, its summary reported (exit 1 if a
    daemon failed)."""
    try:
        summary = realtime_run(args, cfg, duration, log_dir)
    except DaemonFailed as exc:
        print(f"robot3 sim: {exc}", file=sys.stderr)
        return 1
    report(summary, args.json, print_two_process_summary)
    return 0


Watch = Callable[[dict[str, "subprocess.Popen[str]"]], None]


def realtime_run(args: argparse.Namespace, cfg: Robot3Config, duration: float,
                 log_dir: Path | None = None, watch: Watch | None = None,
                 llc_args: Sequence[str] = (), hosts: TwoHosts | None = None) -> dict[str, Any]:
    """Relay, plant (for the `sim` HAL), HLC and LLC as processes; one summary of their
    reports. Raises DaemonFailed naming the process that failed.

    The LLC's `--duration` is the run: the plant starts first, then the HLC, the LLC once the
    HLC's port is open, and the HLC is stopped (SIGTERM, a clean stop) when the LLC has ended,
    so every sensor frame of the run has a listener; the plant ends when the LLC has closed its
    HAL. The others' own `--duration` is only a backstop. `watch(processes)`, if given, is
    called every 20 ms while the LLC runs (`robot3 bench soak` reads their memory there).
    `llc_args`: more of `robot3 llc`'s options (`robot3 latency-test`'s `--mlock`).

    `hosts` (`tools.netns`): the two-host shape instead of the relay — the LLC (and the plant,
    its hardware) in one network namespace listening on TCP, the HLC in the other dialling it
    (`tcp://`, which redials, so the order they come up in does not matter); authentication is
    the config's (`link.auth_key_file`, through `args.overrides`)."""
    common = [*(["--config", args.config] if args.config else []),
              *(x for o in args.overrides for x in ("--set", o))]
    cli = [sys.executable, "-m", "tools.cli"]
    hlc_extra = ["--duty-file", os.path.abspath(args.duty_file)] if args.duty_file else []
    log_args = ["--log", str(log_dir)] if log_dir is not None else []
    # three processes, three servers: the LLC's (/llc) on the port, the HLC's (/hlc) on the next,
    # the plant's (/sim) on the one after
    llc_live = ["--live", "--live-port", str(args.live_port)] if args.live else []
    hlc_live = ["--live", "--live-port", str(args.live_port + 1)] if args.live else []
    daemons: dict[str, subprocess.Popen[str]] = {}
    interrupted = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal interrupted
        interrupted = True
        for proc in daemons.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)  # each stops cleanly and still reports

    wall0 = time.perf_counter()
    plant_path = f"/dev/shm/robot3-plant-{os.getpid()}"  # this run's: two runs never share one
    relay = (_spawn([sys.executable, "-m", "protocol.relay", "--baud", str(cfg.link.baud)])
             if hosts is None else None)
    llc_in, hlc_in = ([], []) if hosts is None else (hosts.run_in(hosts.llc_ns), hosts.run_in(hosts.hlc_ns))
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    keys = KeyForwarder() if args.scenario == TELEOP else None  # the terminal's keys to the teleop HLC
    outputs: dict[str, tuple[str, str]] = {}
    relay_counters: dict[str, Any] = {}
    try:
        if relay is not None:
            port_a, port_b = _relay_ports(relay)
        else:
            assert hosts is not None
            port_a = f"tcp-listen://{hosts.llc_addr}:{TWO_HOSTS_PORT}"
            port_b = f"tcp://{hosts.llc_addr}:{TWO_HOSTS_PORT}"
        # the others' own end, a backstop only: the longest this parent waits for them, every wait
        # in turn (a loaded machine spends tens of seconds starting four Python processes)
        backstop = repr(PLANT_START_S + PORT_OPEN_S + duration + 2 * MARGIN_S)
        # what the scenario needs of the plant and of the HLC, before the user's --set, for both
        scenario_sets = [x for o in scenario_overrides(args.scenario) for x in ("--set", o)]
        llc_hal, judge = ["--hal", cfg.llc.hal], []
        if cfg.llc.hal == "sim":  # the virtual robot in its own process, as hardware is
            shared = [*scenario_sets, *common, "--set", f"hal.plant.path={plant_path}"]
            plant_live = ["--live", "--live-port", str(args.live_port + 2)] if args.live else []
            daemons["plant"] = _spawn([*llc_in, *cli, "plant", *log_args, *plant_live, "--duration", backstop,
                                       "--json", *shared])
            llc_hal = ["--hal", "plant", "--set", f"hal.plant.path={plant_path}"]
            # a posture scenario is judged on the plant's truth, in the HLC as lockstep does
            judge = (["--judge", plant_path, "--judge-wait", repr(PLANT_START_S)]
                     if args.scenario in POSTURE_SCENARIOS else [])
        # the HLC starts beside the plant, not after it: their start-ups (imports, kernels, the
        # model) overlap; it waits for the plant's file only to judge (`--judge-wait`), and the LLC,
        # which needs both, starts once the plant serves and the HLC's port is open
        scenario = ["--teleop"] if args.scenario == TELEOP else ["--scenario", args.scenario]
        hlc = daemons["HLC"] = _spawn([*hlc_in, *cli, "hlc", "--port", port_b, *scenario,
                                       *hlc_extra, *log_args, *hlc_live, "--duration", backstop, "--json",
                                       "--status", *judge, *scenario_sets, *common],
                                      stdin=None if keys is None else keys.stdin)
        hlc_err = StatusReader(hlc, show=sys.stderr.isatty() and not args.json)
        if keys is not None:
            keys.start(hlc)
        if "plant" in daemons:
            _wait_serving(daemons["plant"])
        if relay is not None:  # a pty: the LLC starts once the HLC listens (a TCP dialler redials)
            _wait_port_open(hlc, port_b)
        if not interrupted and hlc.poll() is None:  # an HLC that died is reported below
            llc = daemons["LLC"] = _spawn([*llc_in, *cli, "llc", "--port", port_a, *llc_hal, *log_args,
                                           *llc_live, *llc_args, "--duration", repr(duration), "--json",
                                           *scenario_sets,
                                           *common])
            # counted from the LLC's start: the run's length does not include the others' start-up
            deadline = time.monotonic() + duration + MARGIN_S
            while llc.poll() is None and time.monotonic() < deadline:
                hlc_err.poll(0.02)
                if keys is not None:
                    keys.pump()
                if watch is not None:
                    watch({**daemons, **({"relay": relay} if relay is not None else {})})
        # the run is over: a clean stop, it still reports. Not if a signal already asked it to
        # stop (`on_signal`): a second one, reaching it after its loop had ended and its handlers
        # were restored, killed it in its own clean stop ("the HLC daemon exited with -15")
        if hlc.poll() is None and not interrupted:
            hlc.send_signal(signal.SIGTERM)
        ending = time.monotonic() + MARGIN_S  # for the HLC and the plant to write their logs and end
        while hlc.poll() is None and time.monotonic() < ending:
            hlc_err.poll(0.02)
        hlc_err.done()
        plant = daemons.get("plant")  # ends by itself once the LLC has closed its HAL
        while plant is not None and plant.poll() is None and time.monotonic() < ending:
            time.sleep(0.02)
        # the LLC first: a plant waits for the LLC to close its HAL, so a hung LLC holds it up too
        for name, proc in sorted(daemons.items(), key=lambda item: item[0] != "LLC"):
            if proc.poll() is None:
                outputs[name] = _stop(proc)
                last = (outputs[name][1].strip().splitlines() or ["no output"])[-1]
                when = f"{duration + MARGIN_S:g} s of its start" if name == "LLC" else \
                    f"{MARGIN_S:g} s of the run's end"
                raise DaemonFailed(f"the {name} daemon did not end within {when} (its last words: {last})")
            out, err = proc.communicate()
            outputs[name] = (out, hlc_err.rest(err)) if name == "HLC" else (out, err)
        reports = {name: _report(name, daemons[name], *outputs[name]) for name in daemons}
        if "LLC" not in reports:
            raise DaemonFailed("interrupted before the LLC daemon started")
        plant_report = reports.get("plant")
        if plant_report is not None:  # where the robot ended up is the plant's to say
            for key in ("body_pose_end", "truth_rows"):
                if key in plant_report:
                    reports["LLC"][key] = plant_report[key]
    finally:
        if keys is not None:
            keys.close()
        for proc in daemons.values():
            if proc.poll() is None:
                _stop(proc)
        if relay is not None:
            out, _ = _stop(relay)
            with contextlib.suppress(ValueError, IndexError, TypeError):
                relay_counters = json.loads(out.strip().splitlines()[-1]).get("counters", {})
        for sig, old in previous.items():
            signal.signal(sig, old)
    summary = combine(args, cfg, duration, reports["LLC"], reports["HLC"], relay_counters,
                      interrupted, time.perf_counter() - wall0)
    if hosts is not None:
        summary["processes"] = "llc + hlc + plant in two network namespaces over TCP"
        summary["two_hosts"] = {"llc_ns": hosts.llc_ns, "hlc_ns": hosts.hlc_ns, "port": port_a}
    elif "plant" in reports:
        summary["processes"] = "llc + hlc + plant + relay"
    if "plant" in reports:
        summary["plant"] = reports["plant"]
    if "figures" in reports["HLC"]:
        summary["figures"] = reports["HLC"]["figures"]
    return summary


def combine(args: argparse.Namespace, cfg: Robot3Config, duration: float, llc: dict[str, Any],
            hlc: dict[str, Any], relay: dict[str, Any], interrupted: bool, wall_s: float) -> dict[str, Any]:
    """Both reports and the figures that need both: delivery and latency on the shared clock."""
    sent, received = llc["sensor_frames_sent"], hlc["sensor_frames_received"]
    in_session = llc["sensor_frames_sent_in_session"]
    # latency = arrival - (LLC t0 + time of the frame's last sampling tick), CLOCK_MONOTONIC on both
    origin = llc["t0_monotonic_ns"] + llc["sensor_slot"] * 1_000_000_000 // cfg.llc.tick_hz
    offsets = hlc["arrival_offset_ns"]
    latency = {f"latency_{key}_ms": None if offsets[key] is None else round((offsets[key] - origin) / 1e6, 3)
               for key in ("min", "p50", "p99", "max")}
    # a trip that left a side without a session for good is the other going away at the end
    trips = llc["watchdog_trips"]
    trips_before_end = trips - (1 if llc["final_state"] == "link_lost" else 0)
    lost_before_end = hlc["link_lost"] - (1 if hlc["final_state"] != "running" else 0)
    return {
        "speed": "realtime",
        "processes": "llc + hlc + relay",
        "scenario": args.scenario,
        "hal": llc["hal"],
        "pulse_scheme": llc["pulse_scheme"],
        "baud": cfg.link.baud,
        "duration": duration,
        "interrupted": interrupted or llc["interrupted"],  # the HLC is always stopped by a signal
        "wall_seconds": round(wall_s, 3),
        "ticks": llc["ticks"],
        "overruns": llc["overruns"],
        "late_max_us": llc["late_max_us"],
        "sensor_frames_sent": sent,
        "sensor_frames_sent_in_session": in_session,
        "sensor_frames_received": received,
        "delivered_fraction": round(received / sent, 4) if sent else None,
        "delivered_fraction_in_session": (round(min(received, in_session) / in_session, 4)
                                          if in_session else None),
        **latency,
        "jitter_p99_us": hlc["jitter_p99_us"],
        # sample to command, measured by the LLC (its ticks: no shared clock needed)
        "loop_latency_p50_ms": llc.get("loop_latency_p50_ms"),
        "loop_latency_p99_ms": llc.get("loop_latency_p99_ms"),
        "stale_commands": llc.get("stale_commands"),
        "handshakes_llc": llc["handshakes"],
        "handshakes_hlc": hlc["handshakes"],
        "watchdog_trips": trips,
        "watchdog_trips_before_end": trips_before_end,
        "hlc_link_lost": hlc["link_lost"],
        "hlc_link_lost_before_end": lost_before_end,
        "txn_ok": hlc["txn_ok"],
        "txn_failed": hlc["txn_failed"],
        "recoveries": hlc.get("recoveries", []),
        "valves_safe_at_end": llc["valves_safe_at_end"],
        "llc": llc,
        "hlc": hlc,
        "relay": relay,
    }


def print_two_process_summary(s: dict[str, Any]) -> None:
    def ms(value: float | None) -> str:
        return "-" if value is None else f"{value:.2f}"

    fraction = s["delivered_fraction"]
    print("\n".join([
        f"robot3 sim: scenario {s['scenario']} on the {s['hal']} HAL, {s['pulse_scheme']} PWM, speed "
        f"realtime: LLC and HLC as two processes over the emulated {s['baud']} bps link"
        f"{' (interrupted)' if s['interrupted'] else ''}",
        f"  LLC: {s['ticks']} ticks, overruns {s['overruns']}, worst lateness {s['late_max_us']:.1f} us; "
        f"handshakes {s['handshakes_llc']}, watchdog trips {s['watchdog_trips']} "
        f"({s['watchdog_trips_before_end']} before the end)",
        f"  HLC: sensor frames received {s['sensor_frames_received']} of {s['sensor_frames_sent']} sent"
        f"{'' if fraction is None else f' ({100 * fraction:.1f} %)'}; "
        f"latency p50 {ms(s['latency_p50_ms'])} ms, p99 {ms(s['latency_p99_ms'])} ms; "
        f"transactions ok {s['txn_ok']}, failed {s['txn_failed']}",
        f"  loop latency (sample to command taken, by the LLC): {_loop_latency(s)}",
        f"  valves safe at end: {'yes' if s['valves_safe_at_end'] else 'NO'}",
    ]))
    pose = s["llc"].get("body_pose_end") if isinstance(s.get("llc"), dict) else None
    if isinstance(pose, dict):
        print(f"  body at end: x {pose['x']:+.3f} y {pose['y']:+.3f} z {pose['z']:.3f} m, "
              f"roll {math.degrees(pose['roll']):+.1f} pitch {math.degrees(pose['pitch']):+.1f} deg")
    for line in [*recovery_lines(s.get("recoveries")), *figures_lines(s.get("figures"))]:
        print(line)
