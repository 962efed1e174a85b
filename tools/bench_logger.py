"""`robot3 bench logger`: what logging the whole robot costs, loses and weighs.

One lockstep run of the simulated robot (the `sim` plant at 8 kHz, LLC, HLC, emulated line)
without a log and one with the full log (llc.mcap, hlc.mcap, sim.mcap), back to back in one
process. The log's writers run non-blocking here, as on the robot: a writer that fell behind
would drop records, and they are counted. The run goes as fast as the machine allows (4-5x
real time), so a writer that keeps up here keeps up at real time with margin.

- `cpu_fraction`: CPU seconds the log cost per second of robot time, as a fraction of one core:
  the writer processes' own CPU time (reaped with os.wait4) plus what the controller's process
  spent encoding and handing over records (its CPU time with the log minus without). Real time
  is what the robot runs at, so this is the share of a core logging takes on the robot.
- `dropped`: records the hand-off dropped (all three files) plus scheduler frames and plant
  truth rows nobody took.
- `bytes_per_s`: bytes of the run directory per second of robot time.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from config import Robot3Config
from hlc.scenarios import ValveSweepScenario
from mcaplog.handoff import PipeSink
from timeline.lockstep import run_lockstep


def _discard(frame: object) -> None:
    pass


def _cpu_run(cfg: Robot3Config, seconds: float, log_dir: Path | None) -> tuple[float, Any]:
    cpu0 = time.process_time()
    result = run_lockstep(cfg, ValveSweepScenario(cfg), seconds, consume=_discard, log_dir=log_dir,
                          log_blocking=False)
    return time.process_time() - cpu0, result


def bench_logger(cfg: Robot3Config, seconds: float) -> dict[str, Any]:
    base = Path(tempfile.mkdtemp(prefix="robot3-bench-logger-"))
    try:
        plain_cpu, _ = _cpu_run(cfg, seconds, None)
        run_dir = base / "run"
        log_cpu, result = _cpu_run(cfg, seconds, run_dir)
        sim_s = result.ticks / cfg.llc.tick_hz
        writers = [s for s in result.sinks if isinstance(s, PipeSink)]
        writer_cpu = sum(s.writer_cpu_s or 0.0 for s in writers)
        producer_cpu = max(0.0, log_cpu - plain_cpu)
        dropped_handoff = sum(s.dropped for s in result.sinks)
        truth = getattr(result.hal, "truth_recorder", None)
        dropped_truth = truth.dropped if truth is not None else 0
        size = sum(p.stat().st_size for p in run_dir.glob("*.mcap"))
        records = sum(s.records for s in result.sinks)
        return {
            "cpu_fraction": (writer_cpu + producer_cpu) / sim_s,
            "writer_cpu_fraction": writer_cpu / sim_s,
            "producer_cpu_fraction": producer_cpu / sim_s,
            "dropped": dropped_handoff + result.scheduler.frames.dropped + dropped_truth,
            "dropped_by_handoff": dropped_handoff,
            "bytes_per_s": size / sim_s,
            "records_per_s": records / sim_s,
            "sim_seconds": sim_s,
            "files": {p.name: p.stat().st_size for p in sorted(run_dir.glob("*.mcap"))},
            "hal": cfg.llc.hal,
            "tick_hz": cfg.llc.tick_hz,
        }
    finally:
        shutil.rmtree(base, ignore_errors=True)
