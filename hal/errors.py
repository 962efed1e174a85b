"""The HAL package's one exception tree."""

from __future__ import annotations


class HalError(Exception):
    """An I/O backend failed or refused; the backend is in its safe state when this is raised."""


class HalUnavailableError(HalError):
    """The named backend cannot be used here (unknown name, or its optional package is missing)."""


class HalCapabilityError(HalError):
    """The configuration asks for something the backend cannot do (rate, channels, scheme)."""
