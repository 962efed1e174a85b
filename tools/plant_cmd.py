"""`robot3 plant`: the simulated Robot 3 as its own process, for an LLC on the `plant` HAL.

Creates the shared file (`hal.plant.path`), says `robot3 plant: serving at PATH` on stderr once
an LLC may open it, and serves one LLC run (`sim_backend.plant_server`): it ends when that LLC
closes its HAL, on SIGINT/SIGTERM, or after `--duration` (a backstop). With `--log DIR` it writes
the plant's truth, `DIR/sim.mcap`, on the LLC's clock (the tick-0 time the LLC publishes), and
with `--live` serves it to the Foxglove app (`robot3 sim --live` puts it on the live port + 2).
Exit status: 0 done, 2 bad usage or config, 1 the plant failed (the message says why).

The plant stands in for hardware, which no other task on the machine delays: once its log
writers and live server are started, its serving thread takes every CPU but the tick's and
SCHED_FIFO `PLANT_PRIORITY_BELOW_TICK` below the tick's (below the LLC's link thread too),
as `[realtime]` allows (each step reported in the summary's `rt`). It sleeps `hal.plant.poll_s`
between steps, so it never holds a CPU for long. Without it, a loaded machine (a test suite
on both CPUs beside a real-time run) starved it past `hal.plant.stale_ms` and the LLC faulted
on stale samples.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from typing import Any

from hal.plant_shm import W_TIME0_NS
from llc.rtsetup import beside_the_tick
from sim_backend.plant_server import PlantServer, PlantServerError
from timeline.lockstep import plant_summary
from tools.common import add_live_arguments, config_from, log_dir_from, report
from tools.errors import UsageError

PLANT_PRIORITY_BELOW_TICK = 30  # the link thread is 10 below: the plant yields to it


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("--log", metavar="PATH", default=None, help="run directory for sim.mcap")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="end after S seconds even if the LLC has not closed (a backstop)")
    add_live_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


class TruthLog:
    """The plant's truth rows into `sim.mcap`, once the LLC has said when its tick 0 was."""

    def __init__(self, server: PlantServer, directory: Any, live_port: int | None) -> None:
        from mcaplog.recorders import SimRecorder, make_sink

        cfg, hal = server.cfg, server.hal
        self.server = server
        self.clock = {"source": "realtime", "time0_ns": "0", "tick_hz": str(cfg.llc.tick_hz)}
        self.sink = make_sink(directory, "sim", cfg, self.clock, attachments=hal.attachments(),
                              live_port=live_port)
        ring = hal.truth_recorder
        self.recorder = SimRecorder(self.sink, cfg.llc.tick_hz, 0, ring.columns)
        self.ring = ring
        self.started = False

    def drain(self) -> None:
        if not self.started:  # rows wait in the ring (2 s of them) until the clock is known
            time0 = self.server.memory.words[W_TIME0_NS]
            if not time0:
                return
            self.recorder.time0_ns = time0
            self.sink.add_metadata("robot3.clock", {**self.clock, "time0_ns": str(time0)})
            self.started = True
        rows = self.ring.drain()
        if len(rows):
            self.recorder.truth(rows)
        self.sink.pump()

    def finish(self) -> None:
        if self.started:
            self.drain()
        self.sink.end()
        self.sink.close()


def run(args: argparse.Namespace) -> int:
    if args.duration is not None and not 0 < args.duration <= 7 * 24 * 3600:
        raise UsageError(f"--duration {args.duration}: must be > 0 s and at most a week")
    cfg = config_from(args)
    log_dir = log_dir_from(args, "plant", ("sim",))
    server = PlantServer.create(cfg)
    stop = False

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    log: TruthLog | None = None
    failed: Exception | None = None
    ended = "failed"
    rt: list[Any] = []
    wall0 = time.monotonic()
    try:
        server.open()
        live = args.live_port if args.live else None
        log = TruthLog(server, log_dir, live) if log_dir is not None or live is not None else None
        rt = beside_the_tick(cfg.realtime, PLANT_PRIORITY_BELOW_TICK, "plant")
        print(f"robot3 plant: serving at {server.memory.path}", file=sys.stderr, flush=True)
        deadline = None if args.duration is None else wall0 + args.duration
        ended = server.run(lambda: stop, None if log is None else log.drain, deadline)
    except PlantServerError as exc:
        failed = exc
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        if log is not None:
            log.finish()
        server.close(failed=failed is not None)
    c = server.counters
    summary = {**plant_summary(server.hal), "role": "plant", "ended": ended, "path": server.memory.path,
               "served_tick": c.served_tick,
               "serves": c.serves, "edges": c.edges, "behind_max_ticks": c.behind_max_ticks,
               "held_ticks": c.held_ticks, "holds": c.holds, "late_edges": c.late_edges,
               "wall_seconds": round(time.monotonic() - wall0, 3),
               "rt": {step.name: step.detail if step.applied else f"not applied: {step.detail}"
                      for step in rt},
               "error": None if failed is None else str(failed)}
    report(summary, args.json, lambda s: print(f"robot3 plant: {s['ended']} after tick {s['served_tick']}, "
                                               f"{s['serves']} steps, {s['edges']} valve changes"
                                               + (f"; {s['error']}" if s["error"] else "")))
    if failed is not None:
        print(f"robot3 plant: {failed}", file=sys.stderr)
        return 1
    return 0
