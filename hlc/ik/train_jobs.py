"""`robot3 ik train`'s per-leg training, in worker processes, `--jobs` legs side by side.

Each leg's fit (`hlc.ik.network.train`) is independent of the others and seeded on its own, so
the legs can train side by side. Every leg trains in a worker, even with one job, and every
worker's BLAS runs one thread: a BLAS's thread count changes its sums' order and so the
weights' last bits (measured: 1e-10 after a short fit, and a long fit's accept/reject
decisions can grow that), so only this way do the weights not depend on `--jobs` (a test
holds them bit-for-bit equal). Workers are spawned, not forked: the parent has BLAS threads
running and a forked child could inherit a held lock. Their progress comes back through one
queue and is drawn as one bar over all legs (one terminal line cannot hold several).
"""

from __future__ import annotations

import multiprocessing
import os
import queue
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hlc.ik.network import TrainResult
    from hlc.ik.strain_energy import LegModel
    from hlc.ik.tables import IKTable

Progress = Callable[[int, int | None], None]
POLL_S = 0.2  # how often the parent redraws the bar while the workers train
ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")  # read at a BLAS's load


@dataclass(frozen=True)
class TrainJob:
    """One leg's training: its table, its kinematics and the options of `robot3 ik train`."""

    table: IKTable
    leg: LegModel
    neurons_per_joint: int
    iterations: int
    starts: int
    start_points: int
    start_iterations: int
    start_true_iterations: int
    polish: int
    median_rounds: int
    seed: int
    max_points: int | None
    joint_weight: float

    @property
    def name(self) -> str:
        return self.table.leg


def run_job(job: TrainJob, progress: Progress | None = None) -> TrainResult:
    from hlc.ik import network

    return network.train(job.table, neurons_per_joint=job.neurons_per_joint, iterations=job.iterations,
                         starts=job.starts, start_points=job.start_points,
                         start_iterations=job.start_iterations,
                         start_true_iterations=job.start_true_iterations, polish=job.polish,
                         median_rounds=job.median_rounds, seed=job.seed, max_points=job.max_points,
                         joint_weight=job.joint_weight, kinematics=job.leg.batch, progress=progress)


_reports: Any = None  # the worker's end of the progress queue (set by `_start_worker`)


def _start_worker(reports: Any) -> None:
    global _reports
    _reports = reports


def _run_in_worker(job: TrainJob) -> TrainResult:
    last = [-1]

    def report(done: int, total: int | None) -> None:
        # every 10th step and the last: the queue is a pipe, not free
        if _reports is not None and (done - last[0] >= 10 or done == total):
            last[0] = done
            _reports.put((job.name, done, total))

    return run_job(job, report)


def train_in_parallel(jobs: Sequence[TrainJob], workers: int,
                      progress: Progress | None = None) -> dict[str, TrainResult]:
    """Every job's result by leg name, `workers` processes at a time; `progress` gets the steps
    done and to do over all legs. A worker's exception is raised here."""
    ctx = multiprocessing.get_context("spawn")
    reports = ctx.Queue()
    steps: dict[str, tuple[int, int]] = {}

    def drain() -> None:
        while True:
            try:
                name, done, total = reports.get_nowait()
            except queue.Empty:
                break
            steps[name] = (done, total or 0)
        if progress is not None and steps:
            progress(sum(d for d, _ in steps.values()), sum(t for _, t in steps.values()))

    saved = {k: os.environ.get(k) for k in ONE_THREAD}
    os.environ.update({k: "1" for k in ONE_THREAD})  # the workers inherit it; this process's BLAS is loaded
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_start_worker,
                                 initargs=(reports,)) as pool:
            futures: dict[Future[TrainResult], str] = {pool.submit(_run_in_worker, job): job.name
                                                       for job in jobs}
            pending = set(futures)
            while pending:
                _, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
                drain()
            results = {futures[f]: f.result() for f in futures}
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    drain()
    return results
