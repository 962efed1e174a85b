"""`gpiod`: the valve outputs on Linux GPIO lines, through libgpiod v2's Python bindings.

Any GPIO chip the kernel exposes as a character device (/dev/gpiochipN): SoC pins, 8255-style
PC/104 or PCI digital I/O boards with a GPIO driver, shift-register chains (gpio-74x164). All
the valves' lines are requested once, as outputs, inactive, in one line request (the kernel
allows 64 lines a request); valve i is line `[hal.gpiod] lines[i]` (default: offset i).

Two write paths, both one kernel call (GPIO_V2_LINE_SET_VALUES_IOCTL) per write:
- `binding`: `LineRequest.set_values({offset: Value})`, the wrapper's own API. Per write it
  builds a dict of every line's Value and the wrapper maps it again: allocations in the tick.
- `ioctl` (the default): the same ioctl issued directly on the request's fd, with a
  preallocated `struct gpio_v2_line_values {u64 bits; u64 mask;}` — `bits` indexed by a line's
  position in the request, so the valve mask is permuted into that order by six 256-entry byte
  tables built at open (the identity when the lines are in request order: no work at all).
`robot3 bench gpiod` measures the Python cost of both against a recording fake of the
kernel call (no GPIO chip here: the kernel call itself is the same one ioctl in both).

Unchanged masks are not written again (`skip_unchanged`, default on): the lines hold their
value, and a tick that changes no valve then costs no system call.

Safe state: every line inactive, written at open, on close and on any error (the base class).
No hardware safe state: when the process dies the kernel frees the lines and, depending on the
driver, they keep their last value (`has_hardware_safe_state` False; a watchdog relay or the
board's own output-enable must cut the valves' supply then, docs/DEPLOY.md). Outputs only:
this backend has no analog inputs (pair it with an ADC backend).

The binding and the ioctl are injected (`GpiodOutputs(..., binding=, ioctl=)`), so the tests
pass fakes that check every call.
"""

from __future__ import annotations

import fcntl
import struct
from collections.abc import Callable, Sequence
from typing import Any, Self

from config.schema import GpiodConfig, Robot3Config
from hal.base import Capabilities, Hal
from hal.errors import HalCapabilityError, HalError

# _IOWR(0xB4, 0x0F, struct gpio_v2_line_values): linux/gpio.h
GPIO_V2_LINE_SET_VALUES_IOCTL = (3 << 30) | (16 << 16) | (0xB4 << 8) | 0x0F
GPIO_V2_LINES_MAX = 64
_VALUES = struct.Struct("<QQ")  # bits, mask

Ioctl = Callable[[int, int, bytearray, bool], Any]


def _default_ioctl(fd: int, request: int, buf: bytearray, mutate: bool) -> Any:
    return fcntl.ioctl(fd, request, buf, mutate)


class GpiodOutputs(Hal):
    name = "gpiod"

    def __init__(self, cfg: GpiodConfig, valves: int, adc_bits: int = 12, binding: Any = None,
                 ioctl: Ioctl | None = None) -> None:
        super().__init__()
        lines = list(cfg.lines) if cfg.lines else list(range(valves))
        if len(lines) != valves:
            raise HalError(f"gpiod: hal.gpiod.lines has {len(lines)} offsets for {valves} valves")
        if len(set(lines)) != len(lines) or any(o < 0 for o in lines):
            raise HalError("gpiod: hal.gpiod.lines must be distinct offsets >= 0")
        if valves > GPIO_V2_LINES_MAX:
            raise HalError(f"gpiod: {valves} lines do not fit one request (at most {GPIO_V2_LINES_MAX})")
        self.cfg = cfg
        self.lines = lines
        self._binding = binding
        self._ioctl = _default_ioctl if ioctl is None else ioctl
        self._caps = Capabilities(analog_channels=0, adc_bits=adc_bits, digital_outputs=valves,
                                  max_tick_hz=100_000, max_channels_per_slot=0,
                                  samples_all_channels_each_tick=False, has_hardware_safe_state=False)
        self._request: Any = None
        self._fd = -1
        self._buf = bytearray(_VALUES.size)
        self._all = (1 << valves) - 1
        self._tables: list[list[int]] = []
        self._identity = True
        self._written = -1  # nothing written yet
        self._values: tuple[Any, Any] = (None, None)  # Value.INACTIVE, Value.ACTIVE

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        import gpiod  # the optional package: only when this backend is chosen

        return cls(cfg.hal.gpiod, cfg.robot.valves, cfg.robot.adc.bits, binding=gpiod)

    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    # ---- not real-time ----------------------------------------------------------------
    def _do_open(self) -> None:
        g = self._binding
        if g is None:
            raise HalError("gpiod: no binding (build it with GpiodOutputs.from_config)")
        inactive, active = g.line.Value.INACTIVE, g.line.Value.ACTIVE
        settings = g.LineSettings(direction=g.line.Direction.OUTPUT, output_value=inactive,
                                  active_low=self.cfg.active_low)
        self._request = g.request_lines(self.cfg.chip, consumer=self.cfg.consumer,
                                        config={tuple(self.lines): settings})
        order = list(self._request.offsets)
        if sorted(order) != sorted(self.lines):
            raise HalError(f"gpiod: {self.cfg.chip} granted lines {order}, asked for {self.lines}")
        position = [order.index(off) for off in self.lines]  # valve -> bit in the request
        self._identity = position == list(range(len(position)))
        self._tables = [[sum(1 << position[8 * byte + b] for b in range(8)
                             if 8 * byte + b < len(position) and value >> b & 1)
                         for value in range(256)] for byte in range((len(position) + 7) // 8)]
        self._fd = int(self._request.fd)
        self._values = (inactive, active)
        self._written = -1

    def _do_close(self) -> None:
        request, self._request = self._request, None
        self._fd = -1
        if request is not None:
            request.release()

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "chip": self.cfg.chip, "lines": list(self.lines),
                "write_path": self.cfg.write_path, "active_low": self.cfg.active_low,
                "granted_order": list(self._request.offsets) if self._request is not None else None}

    # ---- real-time --------------------------------------------------------------------
    def _do_write(self, tick: int, mask: int) -> None:
        if mask == self._written and tick >= 0 and self.cfg.skip_unchanged:
            return  # the lines hold it; a safe-state write (tick -1) always goes out
        if self._request is None:
            if tick < 0:
                return  # the safe state of a backend that never opened: nothing is driven
            raise HalError("gpiod: not open")
        if self.cfg.write_path == "ioctl":
            if self._identity:
                bits = mask
            else:
                t = self._tables
                bits = 0
                for byte in range(len(t)):
                    bits |= t[byte][(mask >> (8 * byte)) & 0xFF]
            _VALUES.pack_into(self._buf, 0, bits, self._all)
            self._ioctl(self._fd, GPIO_V2_LINE_SET_VALUES_IOCTL, self._buf, True)
        else:
            off, act = self._values
            self._request.set_values({o: act if mask >> v & 1 else off for v, o in enumerate(self.lines)})
        self._written = mask

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        if channels:
            raise HalCapabilityError("gpiod: outputs only, no analog channels (pair it with an ADC backend)")
