"""What every subcommand shares: loading the config from --config/--set, printing JSON."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from collections.abc import Callable
from typing import Any

from config import Robot3Config, load_config


def config_from(args: argparse.Namespace, extra: list[str] | None = None) -> Robot3Config:
    """The run's config: file (or packaged default), then `extra`, then the user's --set."""
    return load_config(args.config, [*(extra or []), *args.overrides])


def emit_json(payload: dict[str, Any]) -> None:
    """Exactly one JSON object on stdout."""
    sys.stdout.write(json.dumps(payload, sort_keys=True) + "\n")
    sys.stdout.flush()


def report(payload: dict[str, Any], as_json: bool, for_a_person: Callable[[dict[str, Any]], None]) -> None:
    """The contract's `--json` (one object), or the command's own text for a person."""
    if as_json:
        emit_json(payload)
    else:
        for_a_person(payload)


def machine() -> dict[str, Any]:
    """Names the machine a figure was measured on."""
    import os

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }
