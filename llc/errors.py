"""The LLC package's one exception tree."""

from __future__ import annotations


class LlcError(Exception):
    """Base of every LLC failure."""


class SchedulerError(LlcError):
    """The scheduler cannot run as configured (unknown scheme, HAL cannot keep up, ...)."""
