"""Where a sweep's runs run: Dask distributed, or this process.

`local` (the default): a `distributed.LocalCluster` of worker processes (one thread each: a
run is one Python loop, and threads would share one GIL) over this machine's CPUs, closed at
the end. `ADDRESS` (`tcp://host:8786`): an existing cluster's scheduler (`dask scheduler`,
`dask worker` on each machine; docs/SCALING.md). `sync`: each run in this process, one after
another, with no engine at all (a debugger can step into a run; the equality test's
reference). Dask is imported here only, and only for those two: `robot3 --help` and the other
commands never load it.

Every run is submitted at once (the client's futures; Dask hands them out as workers free up,
the calibrated ones first, then in submission order) and yielded as it finishes, with the
client's clock at its arrival: with the worker's start and end (`RunResult.started/ended`)
that gives the engine's own cost per run (`overhead`). On Ctrl-C (KeyboardInterrupt in the
loop) `close` cancels what has not finished and shuts the local cluster's workers down; the
caller keeps the rows it has.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import statistics
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any

from tools.errors import UsageError
from tools.sweep_run import RunResult, run_one
from tools.sweep_spec import RunTask

CONNECT_S = 30.0  # for an existing scheduler to answer, and to have a worker


class SyncEngine:
    name = "sync"
    workers = 1

    def results(self, tasks: Sequence[RunTask]) -> Iterator[tuple[RunResult, float]]:
        for task in tasks:
            yield run_one(task), time.time()

    def close(self) -> None:
        pass


class DaskEngine:
    def __init__(self, scheduler: str, workers: int | None) -> None:
        import logging

        from distributed import Client, LocalCluster

        self.name = scheduler
        self._cluster: Any = None
        self._futures: list[Any] = []
        if scheduler == "local":
            n = workers or machine_cpus()
            # processes, one thread each; no dashboard (it wants bokeh, and a port); quiet logs.
            # The workers are started with SIGINT ignored (inherited through their exec): a
            # terminal's Ctrl-C reaches the whole process group, and workers that raised
            # KeyboardInterrupt each printed a traceback; this process stops them (`close`).
            with _sigint_ignored():
                self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                             dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self._cluster)
        else:
            if workers is not None:
                raise UsageError("--workers is for --scheduler local (a cluster has the workers it has)")
            try:
                self.client = Client(scheduler, timeout=CONNECT_S)
                self.client.wait_for_workers(1, timeout=CONNECT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise UsageError(f"--scheduler {scheduler}: {type(exc).__name__}: {exc}") from None
        self.workers = len(self.client.scheduler_info()["workers"])

    def results(self, tasks: Sequence[RunTask]) -> Iterator[tuple[RunResult, float]]:
        from distributed import as_completed

        # pure=False: a run is not cached by its arguments; the key names it in the dashboard.
        # The longer runs first (a calibrated run, 7.1 CPU-s in the shipped example against 4.9:
        # docs/SCALING.md), so that the last run left on one worker while the others idle is a
        # short one; Dask hands out higher priorities first, ties in submission order
        self._futures = [self.client.submit(run_one, t, pure=False, key=f"robot3-run-{i}-{os.getpid()}",
                                            priority=1 if t.calibrate else 0)
                         for i, t in enumerate(tasks)]
        by_future = {f.key: t for f, t in zip(self._futures, tasks, strict=True)}
        for future in as_completed(self._futures):
            try:
                result = future.result()
            except Exception as exc:  # the engine lost the run (a worker died): still a row
                t = by_future[future.key]
                result = RunResult(t.key, error=f"engine: {type(exc).__name__}: {exc}".replace("\n", " "))
            yield result, time.time()

    def close(self) -> None:
        try:
            if self._futures:
                self.client.cancel(self._futures)
            self.client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may set a handler (and a thread's caller has its own Ctrl-C)
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def machine_cpus() -> int:
    """The CPUs this process may use (the local cluster's default worker count)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def engine(scheduler: str, workers: int | None) -> SyncEngine | DaskEngine:
    if workers is not None and workers < 1:
        raise UsageError(f"--workers {workers}: at least 1")
    if scheduler == "sync":
        if workers is not None:
            raise UsageError("--workers is for --scheduler local")
        return SyncEngine()
    if scheduler != "local" and "://" not in scheduler and ":" not in scheduler:
        raise UsageError(f"--scheduler {scheduler!r}: local, sync or a scheduler's ADDRESS (tcp://HOST:PORT)")
    return DaskEngine(scheduler, workers)


def overhead(done: Sequence[tuple[RunResult, float]]) -> dict[str, Any]:
    """What the engine costs a run, from this invocation's results (one clock: a local cluster,
    or a cluster whose machines keep time): `result_lag_s`, from the run's end on its worker
    to its result in this process (the result's transfer, the scheduler's notice); `dispatch_gap_s`,
    on each worker from one run's end to its next run's start (the next task's hand-out and
    transfer; a worker's first run, which also waits for the worker's start, is not counted);
    their sum's median against the runs' own wall time."""
    ran = [(r, t) for r, t in done if r.started]
    lags = [t - r.ended for r, t in ran]
    gaps = []
    by_worker: dict[str, list[RunResult]] = {}
    for r, _ in ran:
        by_worker.setdefault(r.worker, []).append(r)
    for runs in by_worker.values():
        runs.sort(key=lambda r: r.started)
        gaps += [b.started - a.ended for a, b in itertools.pairwise(runs)]
    walls = [r.wall_s for r, _ in ran]

    def med(xs: list[float]) -> float | None:
        return round(statistics.median(xs), 4) if xs else None

    lag, gap, wall = med(lags), med(gaps), med(walls)
    per_run = None if lag is None else lag + (gap or 0.0)
    return {"result_lag_s_median": lag, "dispatch_gap_s_median": gap, "run_wall_s_median": wall,
            "overhead_s_per_run": None if per_run is None else round(per_run, 4),
            "overhead_fraction": round(per_run / wall, 5) if per_run is not None and wall else None}
