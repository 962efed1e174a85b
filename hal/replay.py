"""A HAL backend that plays back recorded analog samples (`robot3 replay --into llc`).

`read_channels` returns, for each channel asked for, the raw count the recording holds for
that very tick; the replay loads the samples one frame at a time (`load_frame`), so memory
stays bounded however long the run. A sample the recording does not hold is refused with a
`ReplaySampleMissing` naming the tick and channel: a replay that made one up would compare
the valves of a different input. Writes are only counted and remembered: nothing is driven.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Self

from hal.base import Capabilities, Hal
from hal.errors import HalError

if TYPE_CHECKING:
    from config.schema import Robot3Config


class ReplaySampleMissing(HalError):
    """The replayed schedule asked for a sample that was not recorded."""


class ReplayHal(Hal):
    name = "replay"

    def __init__(self, channels: int, bits: int, valves: int) -> None:
        super().__init__()
        self._caps = Capabilities(
            analog_channels=channels, adc_bits=bits, digital_outputs=valves,
            # whatever the recording's schedule was, it ran: refuse nothing here
            max_tick_hz=1 << 30, max_channels_per_slot=channels, samples_all_channels_each_tick=True,
            has_hardware_safe_state=False,
        )
        self._first_tick = -1
        self._samples: dict[tuple[int, int], int] = {}
        self.masks_written = 0

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        return cls(cfg.robot.adc.channels, cfg.robot.adc.bits, cfg.robot.valves)

    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    def load_frame(self, first_tick: int, channel: Sequence[int], raw: Sequence[int],
                   tick_offset: Sequence[int]) -> None:
        """The recorded samples of the frame starting at `first_tick` (the `/llc/ticks`
        arrays); the previous frame's are forgotten."""
        self._first_tick = first_tick
        self._samples = {(first_tick + off, ch): value
                         for ch, value, off in zip(channel, raw, tick_offset, strict=True)}

    def forget(self) -> None:
        """No frame loaded: every read is refused (the recording has a gap here)."""
        self._first_tick = -1
        self._samples = {}

    def _do_open(self) -> None:
        pass

    def _do_close(self) -> None:
        pass

    def _do_write(self, tick: int, mask: int) -> None:
        if tick >= 0:
            self.masks_written += 1

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        samples = self._samples
        for ch in channels:
            value = samples.get((tick, ch))
            if value is None:
                where = ("no frame of the recording holds this tick" if self._first_tick < 0
                         else f"the recorded frame from tick {self._first_tick} has no such sample")
                raise ReplaySampleMissing(
                    f"replay: tick {tick} samples channel {ch}, which the recording does not hold "
                    f"({where}; a different slot table, or a frame the log dropped?)")
            out[ch] = value
