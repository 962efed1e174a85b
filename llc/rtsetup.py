"""Real-time process setup for the tick loop, each step optional and reported, never fatal.

None of this is real-time itself: it runs once before the first tick and is undone after
the last. What each step buys the loop (figures for this project's 8 kHz loop are in
/work/shared/MEASURED.md and docs):

- `timer_slack`: prctl(PR_SET_TIMERSLACK). The kernel may defer a SCHED_OTHER task's timer
  wake-up by its slack, 50 µs by default, which is more than the clock's spin margin. (RT
  tasks get no slack from the kernel anyway; this matters when SCHED_FIFO is refused.)
- `cpu_affinity`: pin the calling thread to one CPU, so it never migrates and its caches
  stay warm; the other CPU takes the rest of the system.
- `sched_fifo`: SCHED_FIFO priority, so a waking tick preempts every normal task at once.
  A SCHED_FIFO task that never sleeps is throttled by the kernel (sched_rt_runtime_us:
  stopped for 50 ms of every second), so the loop must sleep for most of each tick; this
  step refuses a spin margin longer than half a tick for that reason.
- `gc_freeze`: gc.collect(); gc.freeze(); gc.disable(). The cyclic collector would stop the
  loop for milliseconds at an unpredictable tick; the tick path creates no cycles, so
  reference counting frees everything it allocates.
- `mlockall`: lock current and future pages in RAM (MCL_CURRENT | MCL_FUTURE), so no page
  fault ever waits for the disk.

Every step records whether it was applied and why not (missing permission, missing
platform call, not requested); `restore()` undoes what was applied, best effort.

The affinity and the policy are the calling thread's, and threads it starts afterwards
inherit both: start helper threads (link, logger) before `apply()`. Such threads also
share the GIL with the tick: a woken tick waits for the GIL up to the interpreter's switch
interval (`sys.getswitchinterval()`, 5 ms by default) if another thread holds it.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass

from config.schema import RealtimeConfig

PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
MCL_CURRENT = 1
MCL_FUTURE = 2


@dataclass(frozen=True)
class StepResult:
    """One setup step: its name, whether it took effect, and what was set or why not."""

    name: str
    applied: bool
    detail: str

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


def _errno_error(call: str) -> OSError:
    err = ctypes.get_errno()
    return OSError(err, f"{call}: {os.strerror(err)}")


def prctl(option: int, arg: int) -> int:
    """prctl(2) with one argument; raises OSError on failure."""
    zero = ctypes.c_ulong(0)
    result = int(_libc().prctl(ctypes.c_int(option), ctypes.c_ulong(arg), zero, zero, zero))
    if result < 0:
        raise _errno_error("prctl")
    return result


def get_timer_slack() -> int:
    return prctl(PR_GET_TIMERSLACK, 0)


def set_timer_slack(ns: int) -> None:
    prctl(PR_SET_TIMERSLACK, ns)


def mlockall(flags: int) -> None:
    if int(_libc().mlockall(ctypes.c_int(flags))) != 0:
        raise _errno_error("mlockall")


def munlockall() -> None:
    if int(_libc().munlockall()) != 0:
        raise _errno_error("munlockall")


def _thaw(enable: bool) -> None:
    gc.unfreeze()
    if enable:
        gc.enable()


def _reason(exc: BaseException, capability: str = "CAP_SYS_NICE") -> str:
    if isinstance(exc, PermissionError):
        return f"not permitted ({exc.strerror or exc}); needs root or {capability}"
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return f"{type(exc).__name__}: {exc}"


class RealtimeSetup:
    """Applies the `[realtime]` settings to the calling thread, and undoes them.

    `tick_ns` is the tick period, used to refuse SCHED_FIFO when the clock would spin for
    more than half of every tick. `mlock` asks for mlockall (off by default: it pins every
    mapped page of the interpreter, which costs RAM and needs CAP_IPC_LOCK).
    """

    def __init__(self, rt: RealtimeConfig, tick_ns: int, mlock: bool = False) -> None:
        self.rt = rt
        self.tick_ns = tick_ns
        self.mlock = mlock
        self.results: list[StepResult] = []
        self._undo: list[Callable[[], None]] = []

    def apply(self) -> list[StepResult]:
        """Apply every requested step in order; the GC step last, after start-up. Not real-time."""
        self.results = [
            self._mlockall(),
            self._cpu_affinity(),
            self._timer_slack(),
            self._sched_fifo(),
            self._gc_freeze(),
        ]
        return self.results

    def restore(self) -> None:
        """Undo the applied steps in reverse order; a failure to undo one never stops the rest."""
        while self._undo:
            undo = self._undo.pop()
            with contextlib.suppress(Exception):
                undo()

    def __enter__(self) -> list[StepResult]:
        return self.apply()

    def __exit__(self, *exc: object) -> None:
        self.restore()

    @property
    def applied(self) -> dict[str, bool]:
        return {r.name: r.applied for r in self.results}

    # ---- the steps --------------------------------------------------------------------
    def _mlockall(self) -> StepResult:
        name = "mlockall"
        if not self.mlock:
            return StepResult(name, False, "not requested")
        try:
            mlockall(MCL_CURRENT | MCL_FUTURE)
        except Exception as exc:
            return StepResult(name, False, _reason(exc, "CAP_IPC_LOCK"))
        self._undo.append(munlockall)
        return StepResult(name, True, "current and future pages locked")

    def _cpu_affinity(self) -> StepResult:
        name = "cpu_affinity"
        cpu = self.rt.cpu
        if cpu < 0:
            return StepResult(name, False, "not requested (realtime.cpu = -1)")
        if not hasattr(os, "sched_setaffinity"):
            return StepResult(name, False, "os.sched_setaffinity is not available here")
        try:
            previous = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
        except Exception as exc:
            return StepResult(name, False, f"cpu {cpu}: {_reason(exc)}")
        self._undo.append(lambda: os.sched_setaffinity(0, previous))
        return StepResult(name, True, f"pinned to cpu {cpu} (was {sorted(previous)})")

    def _timer_slack(self) -> StepResult:
        name = "timer_slack"
        slack = self.rt.timer_slack_ns
        if slack <= 0:  # PR_SET_TIMERSLACK with 0 would reset to the default, not set 0
            return StepResult(name, False, "not requested (realtime.timer_slack_ns = 0)")
        try:
            previous = get_timer_slack()
            set_timer_slack(slack)
        except Exception as exc:
            return StepResult(name, False, _reason(exc))
        self._undo.append(lambda: set_timer_slack(previous))
        return StepResult(name, True, f"{slack} ns (was {previous} ns)")

    def _sched_fifo(self) -> StepResult:
        name = "sched_fifo"
        priority = self.rt.fifo_priority
        if priority <= 0:
            return StepResult(name, False, "not requested (realtime.fifo_priority = 0)")
        spin_ns = round(self.rt.spin_s * 1e9)
        if spin_ns * 2 > self.tick_ns:
            return StepResult(name, False, (
                f"realtime.spin_s {self.rt.spin_s} spins for more than half of each "
                f"{self.tick_ns} ns tick; a SCHED_FIFO loop that barely sleeps is throttled "
                "by the kernel (sched_rt_runtime_us)"
            ))
        if not hasattr(os, "sched_setscheduler"):
            return StepResult(name, False, "os.sched_setscheduler is not available here")
        try:
            policy = os.sched_getscheduler(0)
            param = os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except Exception as exc:
            return StepResult(name, False, f"priority {priority}: {_reason(exc)}")
        self._undo.append(lambda: os.sched_setscheduler(0, policy, param))
        return StepResult(name, True, f"SCHED_FIFO priority {priority}")

    def _gc_freeze(self) -> StepResult:
        name = "gc_freeze"
        if not self.rt.gc_freeze:
            return StepResult(name, False, "not requested (realtime.gc_freeze = false)")
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self._undo.append(lambda: _thaw(was_enabled))
        return StepResult(name, True, f"{gc.get_freeze_count()} objects frozen, cyclic GC off")


def beside_the_tick(rt: RealtimeConfig, below: int, name: str) -> list[StepResult]:
    """For the calling thread of a process or thread that must keep up with the tick without
    taking its CPU (the LLC's link thread; the simulated plant, which stands in for hardware):
    every CPU but the tick's, and SCHED_FIFO `below` the tick's priority (at least 1). Each
    step best effort and reported as `{name}_affinity`, `{name}_sched_fifo`; nothing to undo
    (the thread or the process ends)."""
    results = []
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
    others = cpus - {rt.cpu}
    if rt.cpu < 0 or not others:
        results.append(StepResult(f"{name}_affinity", False, "no CPU to keep the tick's to itself"))
    else:
        try:
            os.sched_setaffinity(0, others)
            results.append(StepResult(f"{name}_affinity", True, f"cpus {sorted(others)}"))
        except OSError as exc:
            results.append(StepResult(f"{name}_affinity", False, str(exc)))
    priority = max(1, rt.fifo_priority - below)
    if rt.fifo_priority <= 0:
        results.append(StepResult(f"{name}_sched_fifo", False, "not requested (realtime.fifo_priority = 0)"))
    else:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            results.append(StepResult(f"{name}_sched_fifo", True, f"SCHED_FIFO priority {priority}"))
        except (OSError, AttributeError) as exc:
            results.append(StepResult(f"{name}_sched_fifo", False, str(exc)))
    return results
