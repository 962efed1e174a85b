"""`plant`: the virtual Robot 3 in its own process, reached as hardware is — over shared memory
(`hal.plant_shm`), so that the LLC process runs exactly what it runs on the robot, with this
backend in place of the drivers, and the plant's physics costs the tick nothing.

The LLC writes; the plant process (`robot3 plant`, `sim_backend.plant_server`) follows:

- `write_outputs(k, mask)`: a changed mask is stored in the ring of edges as (k, mask), then the
  count that publishes it; every write stores k as the LLC's latest tick. A few word stores.
- `read_channels(k, ...)`: each channel's counts as the plant last published them, of its tick
  `PLANT_TICK` <= k. The plant advances on the tick-stamped edges the LLC wrote (the same valve
  history, tick for tick, that the `sim` HAL gets in lockstep), a millisecond or so at a time,
  so a sample is up to `hal.plant.poll_s` plus the plant's step older than the tick reading
  it: about 1 - 2 ms, against the valves' 4 ms and the 12.5 ms PWM period.

A late LLC shows as late, as on the robot: the plant is never ahead of the ticks the LLC has
written while it runs; while it stalls (its latest tick more than `hal.plant.hold_ms` behind
the wall clock) the plant goes on through the stall on the outputs held, as the robot's physics
does, so the first sample after the stall is fresh (`sim_backend.plant_server`).

A plant that stops publishing is a failed device: a read whose samples are older than
`hal.plant.stale_ms` faults (the safe state, one error naming the plant and the age); an LLC that
writes more edges than the ring holds before the plant took them is refused at the plant (it
cannot know the valves' history), which then fails, and so does this side's next read.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from config.schema import Robot3Config
from hal.errors import HalError
from hal.plant_shm import (
    LLC_CLOSED,
    LLC_OPEN,
    LLC_STOPPED,
    PLANT_FAILED,
    PLANT_SERVING,
    W_EDGES_WRITTEN,
    W_LLC_STATE,
    W_LLC_TICK,
    W_PLANT_STATE,
    W_PLANT_TICK,
    W_TIME0_NS,
    PlantMemory,
    plant_shape,
)
from hal.simulated import PlantHal


class PlantProcessHal(PlantHal):
    name = "plant"

    def __init__(self, cfg: Robot3Config) -> None:
        super().__init__(cfg)
        pc = cfg.hal.plant
        self.path = pc.path
        self.shape = plant_shape(cfg)
        self.stale_ticks = round(pc.stale_ms * 1e-3 * cfg.llc.tick_hz)
        self.memory: PlantMemory | None = None
        self.sample_age_max_ticks = 0  # the oldest sample a read saw (ticks behind the read)
        self._words: memoryview | None = None
        self._mask = -1  # the last mask written (none yet)
        self._tick = 0  # the latest tick written
        self._edges = 0  # edges written
        self._time0_sent = False

    def _do_open(self) -> None:
        memory = PlantMemory.attach(self.path, self.shape)
        w = memory.words
        if w[W_PLANT_STATE] != PLANT_SERVING:
            memory.close()
            raise HalError(f"plant: the plant at {self.path} is not serving (state {w[W_PLANT_STATE]})")
        if w[W_LLC_STATE] != 0:
            memory.close()
            raise HalError(f"plant: the plant at {self.path} has served an LLC already (one LLC a plant)")
        self.memory, self._words = memory, w
        self._ring, self._capacity = memory.edges, memory.shape.capacity
        self._samples = memory.samples
        self._mask, self._tick, self._edges, self._time0_sent = -1, 0, 0, False
        w[W_LLC_STATE] = LLC_OPEN

    def _do_close(self) -> None:
        memory = self.memory
        if memory is None:
            return
        memory.words[W_LLC_STATE] = LLC_CLOSED  # the plant finishes its log and ends
        self._words = None
        self.memory = None
        memory.close()

    # ---- real-time ----------------------------------------------------------------------
    def _do_write(self, tick: int, mask: int) -> None:
        w = self._words
        if w is None:
            return  # the safe-state write of an open that failed, or after close
        if tick == -1:  # the safe state: at the latest tick written; the ticks have ended
            tick = self._tick
            if self._time0_sent:
                w[W_LLC_STATE] = LLC_STOPPED  # not a stall: the plant stops at this tick
        elif not self._time0_sent:  # the first tick's write: the clock has started
            w[W_TIME0_NS] = getattr(self._clock, "t0_wall_ns", 0)
            self._time0_sent = True
        if mask != self._mask:
            slot = self._ring + 2 * (self._edges % self._capacity)
            w[slot] = tick
            w[slot + 1] = mask
            self._edges += 1
            w[W_EDGES_WRITTEN] = self._edges  # after the edge: it publishes it
            self._mask = mask
        if tick > self._tick:
            self._tick = tick
        w[W_LLC_TICK] = self._tick

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        w = self._words
        if w is None:
            raise HalError("plant: read while not open")
        age = tick - w[W_PLANT_TICK]
        if age > self.sample_age_max_ticks:
            self.sample_age_max_ticks = age
            if age > self.stale_ticks:
                state = w[W_PLANT_STATE]
                why = "failed" if state == PLANT_FAILED else f"its samples are {age} ticks old"
                raise HalError(f"plant: the plant process at {self.path} {why} "
                               f"(hal.plant.stale_ms {self.stale_ticks * 1e3 / self.shape.tick_hz:g})")
        base = self._samples
        for ch in channels:
            out[ch] = w[base + ch]

    def describe(self) -> dict[str, object]:
        w = self._words
        return {**super().describe(), "path": self.path, "capacity": self.shape.capacity,
                "plant_pid": None if w is None else int(w[12]), "llc_pid": os.getpid()}
