"""Test-wide settings. Hypothesis runs derandomized by default, so the README's test command
(and CI) sees the same examples every run; `pytest --hypothesis-profile=explore` draws fresh
random examples to look for new failures (run it when changing a property-tested core).
Neither has a deadline: how long an example takes is the machine's load, not the property."""

from __future__ import annotations

from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile("default")
