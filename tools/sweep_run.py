"""One run of a sweep, on whichever worker the engine gives it (or in this process).

The run is `robot3 sim --speed max`'s lockstep run of the scenario (`tools.bench_sim.walk_run`:
the scenario `robot3 sim` builds, `timeline.lockstep.run_lockstep`, the figures' judge on the
plant's truth), on the config the client built and checked (`tools.sweep_spec.plan_runs`), so
a worker reads no file and needs only `pip install robot3`. With `calibrate`, the run first
measures its own valves on the simulator's stand as `robot3 calibrate valves` does
(`sim_backend.calibration.valve_tables`: the same plant config, so the same valve spread and
seed) and walks on those curves (`llc.valve_curves`, a file in a temporary folder, or in the
run's log directory when logged, beside the logs that attach it). It never pins itself to a
CPU (`pin_cpu=False`): the workers share the machine with each other.

Any exception of the run is the run's result (`error`), never the engine's: a failed run is a
row of runs.csv like the others.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import socket
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tools.sweep_spec import RunTask

CURVES_FILE = "valve_curves.json"


@dataclass(frozen=True)
class RunResult:
    key: str
    figures: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    wall_s: float = 0.0  # the whole run on its worker: calibration, build, lockstep, judge
    calibrate_s: float = 0.0
    cpu_s: float = 0.0  # this process's CPU time for the run: its cost on a machine of its own
    worker: str = ""
    started: float = 0.0  # time.time() on the worker: the engine's overhead figures
    ended: float = 0.0


def run_one(task: RunTask) -> RunResult:
    started, t0, cpu0 = time.time(), time.perf_counter(), time.process_time()
    figures: dict[str, Any] = {}
    error, calibrate_s = "", 0.0
    try:
        log_dir = _fresh_dir(task.log_dir)
        with tempfile.TemporaryDirectory(prefix="robot3-sweep-") as tmp:
            cfg = task.cfg
            if task.calibrate:
                from sim_backend.calibration import valve_tables

                c0 = time.perf_counter()
                _, curves = valve_tables(cfg)
                path = (log_dir or Path(tmp)) / CURVES_FILE
                curves.save(path)
                cfg = dataclasses.replace(cfg, llc=dataclasses.replace(cfg.llc, valve_curves=str(path)))
                calibrate_s = time.perf_counter() - c0
            from tools.bench_sim import walk_run

            _, figures = walk_run(cfg, task.duration_s, log_dir, task.scenario, pin_cpu=False)
    except Exception as exc:  # the run's failure is its row, whatever it was
        error = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    return RunResult(task.key, figures, error, time.perf_counter() - t0, calibrate_s,
                     time.process_time() - cpu0, worker_name(), started, time.time())


def _fresh_dir(path: str | None) -> Path | None:
    """The run's log directory, emptied (a resumed run's earlier, unfinished try)."""
    if path is None:
        return None
    p = Path(path)
    if p.exists():
        shutil.rmtree(p)
    p.mkdir(parents=True)
    return p


def worker_name() -> str:
    """The Dask worker's address when in one (distributed is then loaded), else host:pid."""
    if "distributed" in sys.modules:
        from distributed import get_worker

        try:
            return str(get_worker().address)
        except ValueError:  # not in a worker: the client's own process
            pass
    return f"{socket.gethostname()}:{os.getpid()}"
