"""The LLC's real-time core, built once: law, scheduler, sensor tap and tick loop.

The daemon, the lockstep timeline and the replay all run the LLC on this: the daemon's law
(`CommandedLaw.from_config`, on the given valve curves), the scheduler with its slot table,
the tap at the frame's last sampling slot, and the tick loop on a HAL and a clock.
"""

from __future__ import annotations

from dataclasses import dataclass

from config.schema import Robot3Config
from hal.base import Hal
from llc.clock import Clock
from llc.control.commanded import CommandedLaw
from llc.control.valve_curve import ValveCurves
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from llc.tap import SensorTap


@dataclass
class LlcCore:
    law: CommandedLaw
    scheduler: TickScheduler
    tap: SensorTap
    loop: TickLoop

    @property
    def sensor_slot(self) -> int:
        """The slot after whose sample the frame is complete (the tap's)."""
        return self.tap.slot

    @classmethod
    def build(cls, cfg: Robot3Config, hal: Hal, clock: Clock, curves: ValveCurves | None = None) -> LlcCore:
        law = CommandedLaw.from_config(cfg, curves)
        scheduler = TickScheduler.from_config(cfg, law)
        sampling = [slot for slot in range(scheduler.n) if scheduler.channels(slot)]
        # the hook runs after the frame's last sample; a table that samples nothing sends at slot 0
        tap = SensorTap(scheduler.raw, max(sampling) if sampling else 0)
        loop = TickLoop(scheduler, hal, clock, on_slot=(tap.slot, tap),
                        late_skip_ticks=cfg.llc.late_skip_ticks)
        return cls(law, scheduler, tap, loop)
