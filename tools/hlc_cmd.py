"""`robot3 hlc`: the HLC daemon on a serial port (the shell around `hlc.daemon.HlcDaemon`).

Scenario `valve-sweep` (default) enables every joint open-loop and sweeps every valve's duty, with
the posture loop's traffic beside it; `open-loop` plays the contract's `--duty-file`. Ends on
SIGINT/SIGTERM or after `--duration`: nothing is sent after that, the port is closed and a
summary printed. SIGUSR1 sends ESTOP engage, SIGUSR2 ESTOP release and the scenario's ENABLE
again (`HlcDaemon.estop_on_signals`). Exit status as `robot3 llc`.

`--teleop` (scenario `teleop`): the robot stands up and walks as a person says. The scenario's
teleop input is fed by the live view's `/cmd_vel` (with `--live`: the server is started with it
as a client topic before any log sink asks for the server) and by the keyboard on stdin when
stdin is a terminal or a pipe (`robot3 sim --teleop` forwards its terminal's keys through one).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import secrets
import stat
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

from config.dutyfile import DutyFileError, read_duty_file
from config.schema import Robot3Config
from deploy.sdnotify import LivenessPinger, SystemdNotifier
from hal.errors import HalError
from hal.plant_shm import PlantMemory, TruthView, plant_shape
from hlc.daemon import HlcDaemon
from hlc.figures import Judge
from hlc.judges import judge_for
from hlc.posture_scenarios import (
    POSTURE_SCENARIOS,
    TELEOP,
    PostureScenario,
    TeleopScenario,
    build_posture_scenario,
)
from hlc.scenarios import SCENARIOS, OpenLoopScenario, Scenario, ValveSweepScenario
from protocol.transport import open_port
from tools.common import add_live_arguments, add_log_root_arguments, config_from, log_dir_from, report
from tools.daemon_shell import check_duration, check_port_url, stop_on_signals
from tools.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("--port", metavar="URL", default=None,
                        help="pyserial URL or device path (default: link.port from the config)")
    parser.add_argument("--scenario", default=None,
                        help="valve-sweep (default), open-loop (needs --duty-file), or a posture scenario: "
                             "stand, shove, payload, airwalk, walk, turn, square, terrain, teleop")
    parser.add_argument("--teleop", action="store_true",
                        help="scenario teleop: stand up, then walk as /cmd_vel (with --live: the "
                             "Foxglove app's Teleop panel) and the keyboard on stdin say; stop 0.5 s "
                             "after the last command")
    parser.add_argument("--duty-file", metavar="CSV", default=None,
                        help="open-loop duties per PWM period (scenario open-loop)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop by itself after S seconds (default: run until SIGINT/SIGTERM)")
    parser.add_argument("--log", metavar="PATH", default=None, help="run directory for hlc.mcap")
    add_log_root_arguments(parser)
    add_live_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--judge", metavar="PATH", default=None,
                        help="judge the posture scenario on the truth of the plant process whose shared "
                             "file is PATH (`robot3 sim` does): its figures in the summary and the log")
    parser.add_argument("--judge-wait", metavar="S", type=float, default=0.0,
                        help="wait up to S seconds for the plant's file to appear (default 0: it must be "
                             "there); `robot3 sim` starts the HLC beside the plant, not after it")
    parser.add_argument("--status", action="store_true",
                        help="a status line (STATUS_PREFIX ...) on stderr four times a second: what the "
                             "robot is doing (posture scenarios); `robot3 sim` shows it")


def build_scenario(name: str, duty_file: str | None, cfg: Robot3Config) -> Scenario:
    """The scenario by name; every problem is a UsageError, found before the port is opened."""
    if name == "open-loop":
        if duty_file is None:
            raise UsageError("scenario open-loop needs --duty-file CSV")
        try:
            return OpenLoopScenario(cfg, read_duty_file(duty_file, cfg.robot.valves))
        except DutyFileError as exc:
            raise UsageError(str(exc)) from None
    if duty_file is not None:
        raise UsageError("--duty-file goes with --scenario open-loop")
    if name == "valve-sweep":
        return ValveSweepScenario(cfg)
    if name in POSTURE_SCENARIOS:
        return build_posture_scenario(name, cfg)
    raise UsageError(f"unknown scenario {name!r} ({', '.join(SCENARIOS)})")


def scenario_name(scenario: str | None, teleop: bool) -> str:
    """`--scenario` as given, `--teleop` meaning `--scenario teleop` (and no other)."""
    if teleop and scenario not in (None, TELEOP):
        raise UsageError(f"--teleop is scenario {TELEOP}, not {scenario}")
    return TELEOP if teleop else scenario or "valve-sweep"


def run(args: argparse.Namespace) -> int:
    duration = check_duration(args.duration)
    cfg = config_from(args)
    log_dir = log_dir_from(args, "hlc", ("hlc",))
    scenario = build_scenario(scenario_name(args.scenario, args.teleop), args.duty_file, cfg)
    url = args.port or cfg.link.port
    check_port_url(url)
    transport = open_port(url, cfg.link.baud)
    notifier = SystemdNotifier()
    sources = contextlib.ExitStack()
    try:
        teleop_summary = None
        if isinstance(scenario, TeleopScenario):  # its sources first: the live server before any sink
            live_port = args.live_port if args.live else None
            teleop_summary = sources.enter_context(teleop_sources(scenario, cfg, live_port))
        recorder = None
        if log_dir is not None or args.live:
            from mcaplog.recorders import HlcRecorder, make_sink

            now = time.time_ns()
            sink = make_sink(log_dir, "hlc", cfg, {"source": "realtime", "time0_ns": str(now),
                                                   "tick_hz": str(cfg.llc.tick_hz)},
                             live_port=args.live_port if args.live else None)
            recorder = HlcRecorder(sink, now, cfg.llc.tick_hz)
            recorder.event(now, "info", f"hlc started: scenario {scenario.name}, port {transport.name}")
        daemon = HlcDaemon(cfg, transport, scenario, session_id=secrets.randbits(32), recorder=recorder)
        judge, truth = _judge(args.judge, args.judge_wait, scenario, cfg, duration)
        with_status = args.status and isinstance(scenario, PostureScenario)
        status_every = max(1, cfg.llc.pwm_hz // 4) if with_status else 0
        pinger = LivenessPinger(notifier, lambda: daemon.periods)  # liveness = periods stepped

        def on_period(period: int) -> None:
            if period == 0:
                notifier.ready(f"scenario {scenario.name}, link {transport.name}")
            pinger.poll()
            if judge is not None and truth is not None:
                judge.observe(period, truth)
            if status_every and isinstance(scenario, PostureScenario):
                _status(scenario, period, status_every)

        daemon.on_period = on_period

        def stop() -> None:
            notifier.stopping("stopping")
            daemon.request_stop()

        figures: dict[str, Any] | None = None
        try:
            with stop_on_signals(stop), daemon.estop_on_signals():
                summary = daemon.run(duration)
            if judge is not None:
                summary["figures"] = figures = judge.figures()
        finally:
            if truth is not None:
                truth.memory.close()
            if recorder is not None:
                if figures is not None:
                    recorder.event(time.time_ns(), "info", "figures: " + json.dumps(figures, sort_keys=True))
                recorder.event(time.time_ns(), "info", f"hlc stopped after {daemon.periods} periods")
                recorder.sink.close()
    finally:
        sources.close()
        transport.close()
        notifier.stopping("stopped")
        notifier.close()
    if teleop_summary is not None:
        summary["teleop"] = teleop_summary()
    summary["systemd"] = {**notifier.summary(), "watchdog_pings": pinger.pings,
                          "watchdog_withheld": pinger.withheld}
    summary["transport_notes"] = transport.notes
    report(summary, args.json, print_summary)
    return 0


STATUS_PREFIX = "status: "
JUDGE_POLL_S = 0.02  # --judge-wait: how often to look for the plant's file


@contextlib.contextmanager
def teleop_sources(scenario: TeleopScenario, cfg: Robot3Config,
                   live_port: int | None) -> Iterator[Callable[[], dict[str, Any]]]:
    """The teleop scenario's sources while the block runs: the live server accepting `/cmd_vel`
    (`live_port`; started here, so the log's live sink gets this server), the keyboard on stdin
    (a terminal or a pipe). Yields the summary of what they offered."""
    from hlc.teleop.keyboard import REPEATS_PER_TIMEOUT, KeyboardTeleop
    from hlc.teleop.live import cmd_vel_topic
    from mcaplog.live import live_server

    teleop = scenario.teleop
    server = live_server(live_port, client_topics=[cmd_vel_topic(teleop)]) if live_port is not None else None
    keyboard = None
    if _keys_on_stdin():
        keyboard = KeyboardTeleop(teleop, cfg.hlc.teleop, sys.stdin.fileno(),
                                  repeat_s=cfg.hlc.command.timeout_s / REPEATS_PER_TIMEOUT)
        keyboard.start()

    def summary() -> dict[str, Any]:
        c = teleop.counters()
        client = server.client_publish.counts() if server is not None and server.client_publish else None
        return {"accepted": c.accepted, "refused": c.refused, "bad_messages": c.bad_messages,
                "last_problem": c.last_problem, "keyboard_keys": None if keyboard is None else keyboard.keys,
                "client_publish": None if client is None else vars(client)}

    try:
        yield summary
    finally:
        if keyboard is not None:
            keyboard.stop()


def _keys_on_stdin() -> bool:
    """Is stdin a terminal or a pipe (keys to read), not /dev/null or a file (systemd, a script)?"""
    try:
        fd = sys.stdin.fileno()
        return os.isatty(fd) or stat.S_ISFIFO(os.fstat(fd).st_mode)
    except (AttributeError, OSError, ValueError):  # no stdin at all
        return False


def _judge(path: str | None, wait_s: float, scenario: Scenario, cfg: Robot3Config,
           duration: float | None) -> tuple[Judge | None, TruthView | None]:
    """The scenario's judge on the plant process's truth (`--judge PATH`), or nothing; its rows
    allocated for the whole `--duration` up front (flat memory on the wall clock). The plant
    makes its file whole, then renames it into place (`PlantMemory.create`), so waiting for it
    to exist (`--judge-wait`) never attaches to a half-made one."""
    if path is None:
        return None, None
    if not isinstance(scenario, PostureScenario):
        raise UsageError(f"--judge: scenario {scenario.name} has no figures (a posture scenario has)")
    if not (math.isfinite(wait_s) and wait_s >= 0.0):
        raise UsageError(f"--judge-wait must be a finite number of seconds >= 0, got {wait_s}")
    deadline = time.monotonic() + wait_s
    while not os.path.exists(path) and time.monotonic() < deadline:
        time.sleep(JUDGE_POLL_S)
    try:
        memory = PlantMemory.attach(path, plant_shape(cfg))
    except HalError as exc:
        raise UsageError(f"--judge {path}: {exc}") from None
    periods = 0 if duration is None else math.ceil(duration * cfg.llc.pwm_hz) + 1
    return judge_for(scenario, periods), TruthView(memory)


def _status(scenario: PostureScenario, period: int, every: int) -> None:
    if period % every == 0:
        sys.stderr.write(f"{STATUS_PREFIX}{scenario.status()}\n")
        sys.stderr.flush()


def print_summary(s: dict[str, Any]) -> None:
    jitter = s["jitter_p99_us"]
    print("\n".join([
        f"robot3 hlc: scenario {s['scenario']}, {s['wall_seconds']:.2f} s, {s['periods']} periods, "
        f"port {s['port']}{' (stopped by signal)' if s['interrupted'] else ''}",
        f"  sensor frames received {s['sensor_frames_received']} of {s['sensor_frames_expected']} "
        f"expected; inter-arrival jitter p99 {'-' if jitter is None else f'{jitter:.1f} us'}",
        f"  handshakes {s['handshakes']}, link lost {s['link_lost']}, final state {s['final_state']}; "
        f"transactions ok {s['txn_ok']}, failed {s['txn_failed']}, pending {s['txn_pending']}",
        f"  CRC failures {s['decoder']['crc_failures']}, sequence gaps {s['link']['seq_gaps']}, "
        f"credit stalls {s['link']['credit_stalls']}, retransmissions {s['link']['retransmissions']}",
    ]))
    teleop = s.get("teleop")
    if isinstance(teleop, dict):
        print(f"  teleop: commands accepted {teleop['accepted']}, refused {teleop['refused']}, "
              f"messages that were no Twist {teleop['bad_messages']}"
              + (f", keys {teleop['keyboard_keys']}" if teleop["keyboard_keys"] is not None else ""))
