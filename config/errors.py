"""The config package's one exception tree."""

from __future__ import annotations


class ConfigError(Exception):
    """A config file, override or value that cannot be used.

    Carries where it came from (`source`: file path or `--set` item), which key, and why,
    so the message a person sees names all three.
    """

    def __init__(self, source: str, key: str, reason: str) -> None:
        super().__init__(f"{source}: {key}: {reason}")
        self.source = source
        self.key = key
        self.reason = reason
