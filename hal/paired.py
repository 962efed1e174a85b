"""`pair`: one backend's analog inputs with another's digital outputs, as one HAL.

Linux boards seldom carry the robot's ADC and its 48 valve drivers on one device: the usual
build is SPI ADCs (`spidev`) and GPIO lines (`gpiod`). `[hal.pair] inputs = "spidev",
outputs = "gpiod"` (`--set llc.hal=pair`) joins them for the scheduler, which sees one backend:

- capabilities: the analog side of `inputs`, the digital side of `outputs`, the slower of the
  two maximum tick rates, the hardware safe state of `outputs` (the valves are there);
- `read_channels` goes to `inputs`, `write_outputs` to `outputs` (their public methods: each
  masks, counts and reaches its own safe state on its own errors), a safe-state write to
  both; `check` asks both (the ADC's slot timing, the outputs' rate);
- open opens `outputs` first, so the valves are safe before anything else, then `inputs`;
  a failure of either closes what was opened; close closes both, `outputs` first.

Real-time as its parts are: one extra Python call per read and per write.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Self

from config.schema import Robot3Config
from hal.base import Capabilities, Hal, TickClock
from hal.errors import HalError


class PairedHal(Hal):
    name = "pair"

    def __init__(self, inputs: Hal, outputs: Hal) -> None:
        super().__init__()
        self.inputs, self.outputs = inputs, outputs
        i, o = inputs.capabilities, outputs.capabilities
        self._caps = Capabilities(
            analog_channels=i.analog_channels, adc_bits=i.adc_bits, digital_outputs=o.digital_outputs,
            max_tick_hz=min(i.max_tick_hz, o.max_tick_hz), max_channels_per_slot=i.max_channels_per_slot,
            samples_all_channels_each_tick=i.samples_all_channels_each_tick,
            has_hardware_safe_state=o.has_hardware_safe_state)
        self.name = f"pair({inputs.name}+{outputs.name})"

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        from hal.registry import create_hal

        pair = cfg.hal.pair
        return cls(create_hal(pair.inputs, cfg), create_hal(pair.outputs, cfg))

    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    def open(self, clock: TickClock) -> None:
        self.outputs.open(clock)  # the valves safe first
        try:
            self.inputs.open(clock)
        except Exception:
            self.outputs.close()
            raise
        try:
            super().open(clock)
        except Exception:
            self.inputs.close()
            self.outputs.close()
            raise

    def close(self) -> None:
        try:
            super().close()
        finally:
            with contextlib.suppress(HalError):
                self.outputs.close()
            self.inputs.close()

    def check(self, tick_hz: int, max_channels_per_slot: int, every_tick: bool) -> None:
        self.inputs.check(tick_hz, max_channels_per_slot, every_tick)
        self.outputs.check(tick_hz, 0, False)

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "inputs": self.inputs.describe(), "outputs": self.outputs.describe()}

    def _do_open(self) -> None:
        pass  # the parts are opened by `open`

    def _do_close(self) -> None:
        pass  # and closed by `close`

    def _do_write(self, tick: int, mask: int) -> None:
        if tick < 0:  # a safe-state write
            if self.outputs.is_open:
                self.outputs.safe_state()
            return
        self.outputs.write_outputs(tick, mask)

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        self.inputs.read_channels(tick, channels, out)
