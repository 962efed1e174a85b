"""Configuration: the packaged `robot3.toml`, typed frozen config objects, `--set` overrides.

    cfg = load_config(None, ["llc.pulse_scheme=predicted"])
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache, lru_cache
from pathlib import Path

from config.errors import ConfigError
from config.loader import build, load_tree
from config.schema import Robot3Config
from config.slots import SlotPlan, build_slot_plan

__all__ = ["ConfigError", "Robot3Config", "SlotPlan", "build_slot_plan", "load_config"]


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Robot3Config:
    """Load, override and fully validate a config (the slot table included)."""
    if path is None and not overrides:
        return _packaged()
    if path is None:
        return _packaged_with(tuple(overrides), str(Path.cwd()))
    return _load(path, overrides)


@cache
def _packaged() -> Robot3Config:
    """The packaged config as it is: built once a process (the objects are frozen, so one can
    be shared), where a test module or a study asks for it many times (15 ms each here)."""
    return _load(None, ())


@lru_cache(maxsize=64)
def _packaged_with(overrides: tuple[str, ...], cwd: str) -> Robot3Config:
    """The packaged config under `overrides`, built once a process for each set: property
    tests and sweeps ask for the same few many times (10 - 20 ms each; 16 CPU-s of one test
    suite was this). What it depends on is the key: the packaged text, the overrides, and the
    working directory (a relative path in an override is taken from it). An override that is
    refused raises each time (exceptions are not cached)."""
    return _load(None, overrides)


def _load(path: str | Path | None, overrides: Sequence[str]) -> Robot3Config:
    tree, source = load_tree(path, overrides)
    cfg = build(Robot3Config, tree, source)
    build_slot_plan(cfg, source)  # rejects a slot table that cannot work, naming the key
    return cfg
