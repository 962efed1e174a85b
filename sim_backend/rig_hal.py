"""`rig`: the Figure 37 test rig (`rig_plant`) behind the HAL, in lockstep with the tick.

Tick semantics: `write_outputs(k, mask)` is the CPT from the start of tick k (time k/tick_hz,
`cfg.llc.tick_hz`) until the next write; `read_channels(k, ...)` samples at time k/tick_hz.
Writes may be skipped (the mask is held); ticks must never go backwards across writes and
reads. The safe-state write (`tick` -1) takes effect at the latest tick seen.

Real-time cost: an unchanged mask costs one XOR; changed bits switch only their joints'
valves; a read advances only the joint behind the channel. Nothing runs per tick otherwise
(see `rig_plant`). `measure_cost` times it under realistic valve traffic:

    python -m sim_backend.rig_hal [ticks]
"""

from __future__ import annotations

import gc
import sys
import time
from collections.abc import Sequence

from config.schema import Robot3Config
from config.slots import build_slot_plan
from hal.base import Hal
from hal.errors import HalError
from hal.null import NullHal
from hal.simulated import PlantHal
from sim_backend.rig_plant import JointTruth, RigPlant


class RigHal(PlantHal):
    name = "rig"

    def __init__(self, cfg: Robot3Config) -> None:
        super().__init__(cfg)
        self.plant = RigPlant(cfg)
        self._readers = self.plant.readers
        self._mask = 0  # the CPT the plant has been given
        self._tick = 0  # the latest tick seen

    @property
    def tick(self) -> int:
        """The latest tick written or read."""
        return max(self._tick, self.plant.now)

    def truth(self) -> tuple[JointTruth, ...]:
        """Every joint's rig at the latest tick seen (not real-time)."""
        return self.plant.truth(self.tick)

    def describe(self) -> dict[str, object]:
        params = self.plant.valve_params
        return {
            **super().describe(),
            "plant_tick_hz": self.plant.tick_hz,
            "joints": len(self.plant.joints),
            "valve_tau_ms": 1000.0 * params.tau / self.plant.tick_hz,
            "valve_threshold": params.threshold,
        }

    def _do_open(self) -> None:
        self.plant.reset()
        self._mask = 0
        self._tick = 0

    def _do_close(self) -> None:
        pass

    def _do_write(self, tick: int, mask: int) -> None:
        if tick >= self._tick:
            self._tick = tick
        elif tick == -1:
            tick = self._tick = max(self._tick, self.plant.now)
        else:
            raise HalError(f"rig: write at tick {tick} after tick {self._tick}")
        changed = mask ^ self._mask
        if changed:
            self._mask = mask
            self.plant.switch_valves(tick, changed, mask)

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        if tick < self._tick:  # a later write would otherwise land in a joint's past
            raise HalError(f"rig: read at tick {tick} after tick {self._tick}")
        self._tick = tick
        readers = self._readers
        for ch in channels:
            out[ch] = readers[ch](tick)


# ---- cost measurement (not the tick path) ------------------------------------------------
def traffic(cfg: Robot3Config, periods: int = 16) -> list[int]:
    """Masks for `periods` PWM periods: every joint's two valves switch on at the joint's
    period start (staggered by the slot table) and off after a duty that varies per valve
    and period, 5..94 %. One mask per tick."""
    plan = build_slot_plan(cfg)
    n = plan.ticks_per_period
    masks = [0] * (n * periods)
    for j, joint in enumerate(cfg.robot.joints):
        for valve in (joint.extensor_valve, joint.flexor_valve):
            for p in range(periods):
                start = p * n + plan.joint_phase[j]
                duty = n * (5 + (37 * valve + 11 * p) % 90) // 100
                for k in range(start, start + duty):
                    masks[k % len(masks)] |= 1 << valve
    return masks


def drive(hal: Hal, cfg: Robot3Config, ticks: int) -> float:
    """Drive an open `hal` as the scheduler's shell does (a write every tick, the slot
    table's reads) for `ticks` ticks of `traffic`; the wall time per tick in us."""
    plan = build_slot_plan(cfg)
    slots = plan.slot_channels
    n = plan.ticks_per_period
    masks = traffic(cfg)
    frame = len(masks)
    out = [0] * cfg.robot.adc.channels
    write, read = hal.write_outputs, hal.read_channels
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.thread_time_ns()
        for k in range(ticks):
            write(k, masks[k % frame])
            read(k, slots[k % n], out)
        elapsed = time.thread_time_ns() - start
    finally:
        if was_enabled:
            gc.enable()
    return elapsed / ticks / 1000.0


class _VirtualClock:
    def now_ns(self) -> int:
        return 0


def measure_cost(cfg: Robot3Config, ticks: int) -> float:
    """Microseconds per tick of write_outputs + read_channels on a fresh `rig` HAL
    (including the base class and the driving loop; compare `NullHal` for that part)."""
    hal = RigHal.from_config(cfg)
    hal.open(_VirtualClock())
    try:
        return drive(hal, cfg, ticks)
    finally:
        hal.close()


def _main(argv: Sequence[str]) -> None:
    from config import load_config

    ticks = int(argv[0]) if argv else 80_000
    cfg = load_config()
    null = NullHal.from_config(cfg)
    null.open(_VirtualClock())
    baseline = drive(null, cfg, ticks)
    null.close()
    cost = measure_cost(cfg, ticks)
    print(f"rig: {cost:.2f} us/tick; null backend, same loop: {baseline:.2f} us/tick "
          f"({ticks} ticks)")


if __name__ == "__main__":
    _main(sys.argv[1:])
