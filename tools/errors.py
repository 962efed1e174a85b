"""The tools package's one exception tree."""

from __future__ import annotations


class UsageError(Exception):
    """A command line that cannot be run as given (exit code 2)."""
