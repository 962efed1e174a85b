"""The plant process's core: the `sim` plant (`SimHal`: MuJoCo, the air, the sensors) driven by
the valve history an LLC writes into shared memory (`hal.plant_shm`), its samples published back.

`serve()` is one step with no waiting: take the LLC's latest tick L (first: every edge at or
before L was published before L was, `hal.plant_shm`), replay the edges up to L in order into
the plant as the `sim` HAL's writes, sample every channel at L and publish the counts stamped L.
So the plant's physics sees exactly the valve timeline the LLC wrote, tick for tick — the same
calls the LLC's own `sim` HAL gets in lockstep; only the sampling differs: every channel at the
served tick instead of each at the tick that reads it, so a sample is as old as the time since
the last `serve` (`hal.plant_process` states the bound). The shell (`run`) sleeps
`hal.plant.poll_s` between steps: the plant never spins, and on two CPUs it takes a tenth of one.

A stalled LLC (a tick that started late, its thread preempted or waiting for the GIL: the
LLC's skip policy, `llc.runner`) writes nothing while it stalls, and the valves hold what it
wrote last, as a robot's outputs do while its interrupt is masked. The robot does not stop for
that, and neither does the plant: when the LLC's latest tick is more than `hal.plant.hold_ms`
behind the wall clock (the LLC's tick 0 is in the shared header), `serve(now_tick)` advances
the plant to that far behind the clock on the held outputs, so the first sample the LLC reads
after the stall is as fresh as any (a plant that waited for the LLC's next write gave it the
state from before the stall: at 13 rad/s a joint moved 0.4 rad that the law did not see, and
the next reading faulted it for a slipped pot). A mask the LLC wrote with a tick the plant has
already passed (it was stamped before the stall and written after) takes effect when it is
served, as a late write to a digital output does; `late_edges` counts them.

The plant ends when the LLC closes (its safe-state write is served first), or fails — the
LLC's edges outran the ring before they were taken (the history is lost: the plant cannot
go on), or the plant raised — and says so in the shared header, which the LLC's next read sees.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from config.schema import Robot3Config
from hal.plant_shm import (
    LLC_CLOSED,
    LLC_OPEN,
    NO_TICK,
    PLANT_DONE,
    PLANT_FAILED,
    PLANT_SERVING,
    W_EDGES_WRITTEN,
    W_LLC_STATE,
    W_LLC_TICK,
    W_PLANT_STATE,
    W_PLANT_TICK,
    W_SAMPLES_WRITTEN,
    W_TIME0_NS,
    PlantMemory,
    plant_shape,
)
from sim_backend.sim_hal import SimHal


class PlantServerError(RuntimeError):
    """The plant cannot go on (the message says why); the LLC sees PLANT_FAILED."""


class _WallClock:
    """The clock the plant's HAL is opened with: it never asks the time of a tick."""

    def now_ns(self) -> int:
        return time.monotonic_ns()


@dataclass
class ServeCounters:
    serves: int = 0  # steps that advanced the plant
    edges: int = 0  # valve-mask changes replayed
    behind_max_ticks: int = 0  # the most ticks the LLC was ahead of the plant at a step
    held_ticks: int = 0  # ticks the plant went on through on held outputs (the LLC stalled)
    holds: int = 0  # steps that did so
    late_edges: int = 0  # masks written with a tick the plant had passed: served late
    served_tick: int = NO_TICK  # the latest tick served


class PlantServer:
    """One plant for one LLC run (module doc). `memory`: the plant's side of the shared file."""

    def __init__(self, cfg: Robot3Config, memory: PlantMemory, hal: SimHal | None = None) -> None:
        self.cfg = cfg
        self.memory = memory
        self.hal = hal if hal is not None else SimHal(cfg)
        self.channels = tuple(range(cfg.robot.adc.channels))
        self.counts = [0] * len(self.channels)
        self.counters = ServeCounters()
        self._taken = 0  # edges replayed so far
        self._tick = NO_TICK
        self.hold_ticks = max(1, round(cfg.hal.plant.hold_ms * 1e-3 * cfg.llc.tick_hz))

    @classmethod
    def create(cls, cfg: Robot3Config, path: str | None = None) -> PlantServer:
        return cls(cfg, PlantMemory.create(path or cfg.hal.plant.path, plant_shape(cfg)))

    def open(self) -> None:
        """The plant at rest at tick 0, its samples of tick 0 published, then serving."""
        self.hal.open(_WallClock())
        self._publish(0)
        self.memory.words[W_PLANT_STATE] = PLANT_SERVING

    def close(self, failed: bool = False) -> None:
        w = self.memory.words
        w[W_PLANT_STATE] = PLANT_FAILED if failed else PLANT_DONE
        if self.hal.is_open:
            self.hal.close()
        self.memory.close()

    @property
    def llc_closed(self) -> bool:
        return self.memory.words[W_LLC_STATE] == LLC_CLOSED

    # ---- the step -------------------------------------------------------------------------
    def serve(self, now_tick: int | None = None) -> bool:
        """Bring the plant to the LLC's latest tick, or, with `now_tick` (the tick the wall clock
        is in, on the LLC's clock) and an LLC stalled longer than `hold_ticks`, to `hold_ticks`
        behind the clock on the held outputs (module doc); True if it moved. Raises
        PlantServerError when the valve history is lost."""
        w = self.memory.words
        latest = w[W_LLC_TICK]  # first: the edges up to it are all published by now
        written = w[W_EDGES_WRITTEN]
        capacity = self.memory.shape.capacity
        if written - self._taken > capacity:
            raise PlantServerError(f"plant: the LLC wrote {written - self._taken} valve changes the "
                                   f"plant had not taken, more than the ring's {capacity} "
                                   "(hal.plant.capacity): the valve history is lost")
        ring, write = self.memory.edges, self.hal.write_outputs
        served = self._tick
        i = self._taken
        while i < written:
            slot = ring + 2 * (i % capacity)
            tick = w[slot]
            if tick > latest:  # written after `latest` was read: the next step's
                break
            if tick < served:  # stamped before a stall the plant went on through: served now
                self.counters.late_edges += 1
                tick = served
            write(tick, w[slot + 1])
            i += 1
        self.counters.edges += i - self._taken
        self._taken = i
        target = latest
        if (now_tick is not None and now_tick - self.hold_ticks > latest  # the LLC is stalled ...
                and w[W_LLC_STATE] == LLC_OPEN):  # ... not stopped (its safe-state write) or closed
            target = now_tick - self.hold_ticks
            if target > served:
                self.counters.held_ticks += target - max(latest, served)
                self.counters.holds += 1
        if target <= served:
            return False
        behind = latest - served
        if behind > self.counters.behind_max_ticks and served != NO_TICK:
            self.counters.behind_max_ticks = behind
        self._publish(target)
        return True

    def _publish(self, tick: int) -> None:
        counts = self.counts
        self.hal.read_channels(tick, self.channels, counts)
        w, base = self.memory.words, self.memory.samples
        for ch, value in enumerate(counts):
            w[base + ch] = value
        w[W_PLANT_TICK] = tick  # after the samples: they are of this tick
        self.memory.write_truth(tick, self.hal.body_pose(), self.hal.q.tolist())
        w[W_SAMPLES_WRITTEN] += 1
        self._tick = tick
        self.counters.serves += 1
        self.counters.served_tick = tick

    # ---- the shell's loop -------------------------------------------------------------------
    def wall_tick(self) -> int | None:
        """The tick the wall clock is in on the LLC's clock (its tick 0 from the shared header),
        or None before the LLC's clock has started."""
        t0 = self.memory.words[W_TIME0_NS]
        if not t0:
            return None
        return (time.time_ns() - t0) * self.cfg.llc.tick_hz // 1_000_000_000

    def run(self, should_stop: Callable[[], bool], after_step: Callable[[], None] | None = None,
            deadline_s: float | None = None) -> str:
        """Serve every `hal.plant.poll_s` until the LLC closes, `should_stop()`, or the
        deadline (monotonic seconds); returns why it ended ("llc closed", "stopped",
        "deadline"). `after_step` (the log's drain) runs after each step."""
        poll = self.cfg.hal.plant.poll_s
        sleep, now = time.sleep, time.monotonic
        while True:
            closed = self.llc_closed  # before the step: the safe-state write is then served
            self.serve(None if closed else self.wall_tick())
            if after_step is not None:
                after_step()
            if closed:
                return "llc closed"
            if should_stop():
                return "stopped"
            if deadline_s is not None and now() >= deadline_s:
                return "deadline"
            sleep(poll)
