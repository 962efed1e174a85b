"""One exception tree for the logging package."""

from __future__ import annotations


class LogError(Exception):
    """Anything wrong with writing, reading or checking a log."""


class SchemaError(LogError):
    """A message does not fit its schema (encode) or its bytes do not decode."""


class LogFileError(LogError):
    """A file is not an MCAP log we can read, or is damaged beyond what was recovered."""
