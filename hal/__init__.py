"""Hardware abstraction: the `Hal` base class, its backends and the name -> backend table."""

from hal.base import Capabilities, Hal, TickClock
from hal.errors import HalCapabilityError, HalError, HalUnavailableError
from hal.registry import BACKENDS, backend_class, create_hal

__all__ = [
    "BACKENDS",
    "Capabilities",
    "Hal",
    "HalCapabilityError",
    "HalError",
    "HalUnavailableError",
    "TickClock",
    "backend_class",
    "create_hal",
]
