"""What every simulated plant behind the HAL shares, in process (`sim`, `rig`) or in its own
(`plant`): its capabilities and the constructor the registry calls."""

from __future__ import annotations

from typing import Self

from config.schema import Robot3Config
from hal.base import Capabilities, Hal


def plant_capabilities(cfg: Robot3Config) -> Capabilities:
    """What a simulated plant can do: any channel at any tick, as fast as the work allows, and
    no outputs that go safe by themselves (there is no hardware to do it)."""
    channels = cfg.robot.adc.channels
    return Capabilities(
        analog_channels=channels, adc_bits=cfg.robot.adc.bits, digital_outputs=cfg.robot.valves,
        max_tick_hz=1_000_000, max_channels_per_slot=channels, samples_all_channels_each_tick=True,
        has_hardware_safe_state=False,
    )


class PlantHal(Hal):
    """Base of the simulated backends: what a simulated plant can do, and the constructor the
    registry calls. Subclasses build their plant in `__init__(cfg)` and implement the hooks."""

    def __init__(self, cfg: Robot3Config) -> None:
        super().__init__()
        self._caps = plant_capabilities(cfg)

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        return cls(cfg)

    @property
    def capabilities(self) -> Capabilities:
        return self._caps
