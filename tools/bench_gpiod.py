"""`robot3 bench gpiod`: what one valve write costs in Python on each of the gpiod backend's
paths, in one run, interleaved.

No GPIO chip here, so the kernel call is replaced by a no-op on both paths; each path makes
exactly one GPIO_V2_LINE_SET_VALUES_IOCTL per write on a real chip (libgpiod's C `set_values`
issues that ioctl too), so the difference measured is all there is between them.

- `ioctl_ns`: `GpiodOutputs` with `write_path = "ioctl"`, lines in request order (the mask is
  the bits) and, apart, in a shuffled order (the six byte tables permute it).
- `binding_ns`: `write_path = "binding"` through libgpiod's own `LineRequest.set_values` (the
  installed package's Python wrapper around a no-op `_ext.Request`), or, without the package,
  through a minimal stand-in that only calls the no-op (then marked `binding_wrapper: false`).
- `syscall_reference_ns`: one `os.write` of 16 bytes to /dev/null, for the scale of the one
  system call each path adds on a real chip.

Every write gets a new random mask (so `skip_unchanged` never skips); medians over repeats of
`writes` each; the budget is the 125 us tick.
"""

from __future__ import annotations

import os
import random
import statistics
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any, Literal

from config import Robot3Config
from config.schema import GpiodConfig
from hal.gpiod_backend import GpiodOutputs
from llc.clock import VirtualClock


class _NoopExtRequest:
    """What libgpiod's C extension request offers the wrapper, doing nothing."""

    fd = 3

    def set_values(self, values: dict[int, Any]) -> None:
        pass

    def release(self) -> None:
        pass


def _binding(offsets: list[int], granted: list[int]) -> tuple[Any, bool]:
    """A `gpiod`-shaped module whose request_lines returns the real wrapper (when installed)
    around a no-op request."""
    gpiod: Any
    try:
        import gpiod
    except ImportError:
        gpiod = None
    if gpiod is not None:
        def request_lines(path: str, config: Any, consumer: str | None = None) -> Any:
            req = gpiod.LineRequest(_NoopExtRequest())  # the wrapper over a stand-in extension
            req._chip_name, req._offsets, req._lines = path, list(granted), list(granted)
            req._name_map, req._offset_map = {}, {}
            return req

        return SimpleNamespace(line=gpiod.line, LineSettings=gpiod.LineSettings,
                               request_lines=request_lines), True

    class _Plain:
        offsets, fd = granted, 3

        def set_values(self, values: dict[int, Any]) -> None:
            pass

        def release(self) -> None:
            pass

    values = SimpleNamespace(INACTIVE=0, ACTIVE=1)
    return SimpleNamespace(line=SimpleNamespace(Value=values, Direction=SimpleNamespace(OUTPUT=3)),
                           LineSettings=lambda **kw: kw,
                           request_lines=lambda path, config, consumer=None: _Plain()), False


def _timer(hal: GpiodOutputs, masks: list[int]) -> Callable[[], float]:
    def run() -> float:
        write = hal.write_outputs
        t0 = time.perf_counter_ns()
        for tick, mask in enumerate(masks):
            write(tick, mask)
        return (time.perf_counter_ns() - t0) / len(masks)
    return run


def bench_gpiod(cfg: Robot3Config, writes: int = 20_000, repeats: int = 5) -> dict[str, Any]:
    valves = cfg.robot.valves
    rng = random.Random(1)
    masks = [rng.getrandbits(valves) for _ in range(writes)]
    offsets = list(range(valves))
    shuffled = offsets[:]
    rng.shuffle(shuffled)
    wrapper = False
    hals: dict[str, GpiodOutputs] = {}
    paths: tuple[tuple[str, Literal["ioctl", "binding"], list[int]], ...] = (
        ("ioctl_ns", "ioctl", offsets), ("ioctl_shuffled_ns", "ioctl", shuffled),
        ("binding_ns", "binding", offsets))
    for name, path, granted in paths:
        binding, real = _binding(offsets, granted)
        wrapper = wrapper or (path == "binding" and real)
        hal = GpiodOutputs(GpiodConfig(write_path=path), valves, binding=binding,
                           ioctl=lambda fd, req, buf, mutate: 0)
        hal.open(VirtualClock(cfg.llc.tick_hz))
        hals[name] = hal
    runs: dict[str, list[float]] = {name: [] for name in hals}
    fd = os.open(os.devnull, os.O_WRONLY)
    sys_runs: list[float] = []
    payload = bytes(16)
    try:
        for _ in range(repeats):
            for name, hal in hals.items():  # interleaved: the machine's noise hits all alike
                runs[name].append(_timer(hal, masks)())
            t0 = time.perf_counter_ns()
            for _ in range(writes):
                os.write(fd, payload)
            sys_runs.append((time.perf_counter_ns() - t0) / writes)
    finally:
        os.close(fd)
        for hal in hals.values():
            hal.close()
    out: dict[str, Any] = {name: statistics.median(v) for name, v in runs.items()}
    out.update({"syscall_reference_ns": statistics.median(sys_runs), "binding_wrapper": wrapper,
                "writes_per_repeat": writes, "repeats": repeats, "tick_budget_ns": 1e9 / cfg.llc.tick_hz,
                "faster_path": "ioctl" if out["ioctl_ns"] < out["binding_ns"] else "binding",
                "binding_over_ioctl": out["binding_ns"] / out["ioctl_ns"]})
    return out
