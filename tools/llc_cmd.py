"""`robot3 llc`: the LLC daemon on a serial port (the shell around `llc.daemon.LlcDaemon`).

Opens the HAL backend and the port, runs the tick loop on the real-time clock with the
`[realtime]` settings applied and the link thread beside it, and on SIGINT/SIGTERM (or after
`--duration`) stops at a frame boundary with every valve de-energized, closes the port and
prints a summary. Exit status: 0 done (a signal is the normal way to stop a daemon), 2 bad
usage, config or HAL (including an unknown port URL scheme), 1 a runtime failure such as a
device that cannot be opened.
"""

from __future__ import annotations

import argparse
import secrets
import sys
from pathlib import Path
from typing import Any

from deploy.sdnotify import LivenessPinger, SystemdNotifier
from hal import create_hal
from llc.daemon import LlcDaemon
from llc.rtsetup import RealtimeSetup
from protocol.transport import open_port
from timeline.lockstep import plant_summary
from tools.common import add_live_arguments, add_log_root_arguments, config_from, log_dir_from, report
from tools.daemon_shell import check_duration, check_port_url, stop_on_signals

# The tick waits for the GIL at most this long when the link thread holds it (CPython's
# default, 5 ms, is 40 ticks). Lower costs the link thread more forced switches, which is cheap
# (it runs Python about 2 % of the time) down to 10 us; at 5 us the switches themselves cost as
# many overruns as 25 us did (`robot3 latency-test --baseline`, docs/FIGURES.md "The GIL switch
# interval"). 100 us doubled the overruns with the log on.
SWITCH_INTERVAL_S = 10e-6


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("--port", metavar="URL", default=None,
                        help="pyserial URL or device path (default: link.port from the config)")
    parser.add_argument("--hal", metavar="NAME", default=None, help="HAL backend (default: llc.hal)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop by itself after S seconds (default: run until SIGINT/SIGTERM)")
    parser.add_argument("--log", metavar="PATH", default=None,
                        help="run directory for llc.mcap (and sim.mcap with the sim HAL)")
    add_log_root_arguments(parser)
    add_live_arguments(parser)
    parser.add_argument("--mlock", action="store_true", help="also mlockall() (needs CAP_IPC_LOCK)")
    parser.add_argument("--check-rt", action="store_true",
                        help="report how ready this machine is for the 8 kHz tick (preemption model, "
                        "isolated CPUs, governor, RT limits) and exit")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    duration = check_duration(args.duration)
    cfg = config_from(args, [f"llc.hal={args.hal}"] if args.hal else [])
    if args.check_rt:
        from llc.rtcheck import check_machine, format_report
        from llc.rtcheck import report as rt_report

        report(rt_report(check_machine(cfg)), args.json, lambda r: print(format_report(r)))
        return 0
    log_dir = log_dir_from(args, "llc", ("llc", "sim"))
    url = args.port or cfg.link.port
    check_port_url(url)
    hal = create_hal(cfg.llc.hal, cfg)
    transport = open_port(url, cfg.link.baud)
    switch = sys.getswitchinterval()
    notifier = SystemdNotifier()
    try:
        daemon = LlcDaemon(cfg, transport, hal, session_id=secrets.randbits(32), log_dir=log_dir,
                           live_port=args.live_port if args.live else None)
        setup = RealtimeSetup(cfg.realtime, daemon.clock.tick_ns, mlock=args.mlock)
        # liveness = frames ticked: a wedged tick thread stops the pings (systemd's WatchdogSec)
        pinger = LivenessPinger(notifier, lambda: daemon.scheduler.counters.frames)
        daemon.link.on_pass = pinger.poll

        def ready() -> None:
            report_rt_steps(daemon)
            notifier.ready(f"ticking at {cfg.llc.tick_hz} Hz on the {hal.name} HAL, link {transport.name}")

        daemon.on_ready = ready

        def stop() -> None:
            notifier.stopping("stopping: valves going safe")
            daemon.request_stop()

        sys.setswitchinterval(SWITCH_INTERVAL_S)
        with stop_on_signals(stop):
            summary = daemon.run(duration, setup)
    finally:
        sys.setswitchinterval(switch)
        transport.close()
        notifier.stopping("stopped")
        notifier.close()
    summary["systemd"] = {**notifier.summary(), "watchdog_pings": pinger.pings,
                          "watchdog_withheld": pinger.withheld}
    summary["switch_interval_us"] = SWITCH_INTERVAL_S * 1e6
    summary.update(plant_summary(hal))  # where the simulated robot ended up (sim HAL only)
    summary["transport_notes"] = transport.notes
    report(summary, args.json, print_summary)
    return 0


def report_rt_steps(daemon: LlcDaemon) -> None:
    """At start-up, on stderr (the journal under systemd) and in the log: each real-time step
    applied or not, and why; with SCHED_FIFO on, what the kernel's RT throttling allows."""
    steps = [*daemon.steps, *daemon.link.rt_steps]
    lines = [f"real-time: {s.name} {'applied' if s.applied else 'NOT applied'}: {s.detail}" for s in steps]
    if any(s.name == "sched_fifo" and s.applied for s in steps):
        try:
            runtime = Path("/proc/sys/kernel/sched_rt_runtime_us").read_text().strip()
        except OSError:
            runtime = "unreadable"
        spin = daemon.cfg.realtime.spin_s * daemon.cfg.llc.tick_hz
        lines.append(f"real-time: note: the tick busy-waits {100 * min(spin, 1.0):.0f} % of its CPU under "
                     f"SCHED_FIFO; kernel.sched_rt_runtime_us = {runtime} (the kernel throttles a FIFO task "
                     "past that share of each period; `robot3 llc --check-rt`)")
    for line in lines:
        sys.stderr.write(f"robot3 llc: {line}\n")
        if daemon.log is not None:
            daemon.log.recorder.event(daemon.link.log_time(daemon.link.time_ns()), "info", line)
    sys.stderr.flush()


def print_summary(s: dict[str, Any]) -> None:
    safe = "yes" if s["valves_safe_at_end"] else "NO"
    print("\n".join([
        f"robot3 llc: {s['wall_seconds']:.2f} s on the {s['hal']} HAL, {s['pulse_scheme']} PWM, "
        f"port {s['port']}{' (stopped by signal)' if s['interrupted'] else ''}",
        f"  {s['ticks']} ticks, overruns {s['overruns']}, worst lateness {s['late_max_us']:.1f} us, "
        f"p99 {s['late_p99_us']:.1f} us",
        f"  sensor frames sent {s['sensor_frames_sent']} (in a session {s['sensor_frames_sent_in_session']}, "
        f"dropped {s['sensor_frames_dropped']}); command frames in {s['frames_in']}, "
        f"duty updates {s['duty_updates']}",
        f"  handshakes {s['handshakes']}, watchdog trips {s['watchdog_trips']}, final state "
        f"{s['final_state']}; CRC failures {s['decoder']['crc_failures']}, "
        f"sequence gaps {s['link']['seq_gaps']}",
        f"  valves safe at end: {safe}",
    ]))
