"""`null`: no plant. Outputs go nowhere, every channel reads mid-scale. For latency tests of
the scheduler alone and for tests that need a backend but no physics."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

from config.schema import Robot3Config
from hal.base import Capabilities, Hal


class NullHal(Hal):
    name = "null"

    def __init__(self, analog_channels: int = 42, adc_bits: int = 12, digital_outputs: int = 48) -> None:
        super().__init__()
        self._caps = Capabilities(
            analog_channels=analog_channels,
            adc_bits=adc_bits,
            digital_outputs=digital_outputs,
            max_tick_hz=1_000_000,
            max_channels_per_slot=analog_channels,
            samples_all_channels_each_tick=True,
            has_hardware_safe_state=False,
        )
        self._mid = 1 << (adc_bits - 1)

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        return cls(cfg.robot.adc.channels, cfg.robot.adc.bits, cfg.robot.valves)

    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    def _do_open(self) -> None:
        pass

    def _do_close(self) -> None:
        pass

    def _do_write(self, tick: int, mask: int) -> None:
        pass

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        mid = self._mid
        for ch in channels:
            out[ch] = mid
