"""The HAL: one small base class for every I/O backend, real or simulated.

The public methods do the common work (state checks, masking, counting, reaching the safe
state on any fault) and call one narrow private hook that each backend implements.

Real-time contract (what may be called inside the 125 us tick):
- real-time: `write_outputs`, `read_channels`. They must not allocate containers, take
  locks that can wait, or do I/O that can block beyond the backend's declared bound.
- not real-time: `open`, `close`, `safe_state` (also reached from fault paths), `describe`.

Values are raw ADC counts and one integer valve mask (bit i = valve i energized); scaling
lives above the HAL. The tick index is passed in so that simulated backends advance their
plant in lockstep with the scheduler; timestamps come from the injected clock.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, Self

from hal.errors import HalCapabilityError, HalError

if TYPE_CHECKING:
    from config.schema import Robot3Config


SLOT_BUDGET_FRACTION = 0.5  # of the tick period, for one slot's sampling: the rest of the tick
# holds the valve write, the scheduler's step (laws, pulse engine) and the wake-up jitter


def slot_budget_us(tick_hz: int) -> float:
    """What one slot's sampling may take at `tick_hz` (us): SLOT_BUDGET_FRACTION of the tick."""
    return SLOT_BUDGET_FRACTION * 1e6 / tick_hz


class TickClock(Protocol):
    """What a backend may ask of the clock: the current time in ns (not real-time safe to
    block on; reading it is)."""

    def now_ns(self) -> int: ...


@dataclass(frozen=True)
class Capabilities:
    analog_channels: int
    adc_bits: int
    digital_outputs: int
    max_tick_hz: int
    max_channels_per_slot: int
    samples_all_channels_each_tick: bool  # needed by the `continuous` pulse scheme
    has_hardware_safe_state: bool  # outputs go safe by themselves if the process dies


class Hal(ABC):
    """Base of every I/O backend."""

    name: str = "abstract"

    def __init__(self) -> None:
        self._open = False
        self._clock: TickClock | None = None
        self._all_valves = 0
        self.last_mask = 0
        self.writes = 0
        self.samples = 0

    # ---- not real-time ----------------------------------------------------------------
    @classmethod
    @abstractmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        """Build the backend from the run's config (the registry's one constructor)."""

    @property
    @abstractmethod
    def capabilities(self) -> Capabilities: ...

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self, clock: TickClock) -> None:
        """Acquire the device and put every output in its safe state."""
        if self._open:
            raise HalError(f"{self.name}: already open")
        self._clock = clock
        self._all_valves = (1 << self.capabilities.digital_outputs) - 1
        try:
            self._do_open()
            self._do_write(-1, 0)
        except HalError:
            self._best_effort_close()
            raise
        except Exception as exc:  # a binding's own error: wrap it, name the backend
            self._best_effort_close()
            raise HalError(f"{self.name}: open failed: {exc}") from exc
        self.last_mask = 0
        self._open = True

    def close(self) -> None:
        """De-energize every valve and release the device. Safe to call twice."""
        if not self._open:
            return
        try:
            self.safe_state()
        finally:
            self._open = False
            self._do_close()

    def safe_state(self) -> None:
        """All valves de-energized, now. Reached by `close()` and by every fault path."""
        self.last_mask = 0
        self._do_write(-1, 0)

    def check(self, tick_hz: int, max_channels_per_slot: int, every_tick: bool) -> None:
        """Refuse a schedule this backend cannot run, with a message that says why."""
        caps = self.capabilities
        if tick_hz > caps.max_tick_hz:
            raise HalCapabilityError(
                f"{self.name}: tick_hz {tick_hz} exceeds this backend's maximum {caps.max_tick_hz}"
            )
        if max_channels_per_slot > caps.max_channels_per_slot:
            raise HalCapabilityError(
                f"{self.name}: the slot table samples {max_channels_per_slot} channels in one tick; "
                f"this backend can sample at most {caps.max_channels_per_slot}"
            )
        if every_tick and not caps.samples_all_channels_each_tick:
            raise HalCapabilityError(
                f"{self.name}: the continuous pulse scheme samples every channel every tick, "
                "which this backend cannot do (use simple or predicted)"
            )

    # ---- real-time --------------------------------------------------------------------
    def write_outputs(self, tick: int, mask: int) -> None:
        """Drive all digital outputs at once (bit i = valve i energized). Real-time."""
        mask &= self._all_valves
        try:
            self._do_write(tick, mask)
        except Exception as exc:
            self._fault(f"write at tick {tick}", exc)
        self.last_mask = mask
        self.writes += 1

    def read_channels(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        """Sample `channels` now and store each raw count at `out[channel]`. Real-time."""
        try:
            self._do_read(tick, channels, out)
        except Exception as exc:
            self._fault(f"read at tick {tick}", exc)
        self.samples += len(channels)

    def now_ns(self) -> int:
        assert self._clock is not None
        return self._clock.now_ns()

    def describe(self) -> dict[str, object]:
        """What the backend sees, for a person (`robot3 hal probe`)."""
        return {"backend": self.name, **self.capabilities.__dict__}

    # ---- the hooks a backend implements ------------------------------------------------
    @abstractmethod
    def _do_open(self) -> None: ...

    @abstractmethod
    def _do_close(self) -> None: ...

    @abstractmethod
    def _do_write(self, tick: int, mask: int) -> None:
        """Write the mask. `tick` is -1 for a safe-state write from outside the tick."""

    @abstractmethod
    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None: ...

    # ---- internals --------------------------------------------------------------------
    def _fault(self, what: str, exc: Exception) -> None:
        with contextlib.suppress(Exception):  # the original fault is the one to report
            self.safe_state()
        if isinstance(exc, HalError):
            raise exc
        raise HalError(f"{self.name}: {what} failed: {exc}") from exc

    def _best_effort_close(self) -> None:
        with contextlib.suppress(Exception):
            self._do_close()
