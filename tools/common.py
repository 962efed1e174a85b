"""What every subcommand shares: loading the config from --config/--set, printing JSON."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from typing import Any

from config import Robot3Config, load_config


def config_from(args: argparse.Namespace, extra: list[str] | None = None) -> Robot3Config:
    """The run's config: file (or packaged default), then `extra`, then the user's --set."""
    return load_config(args.config, [*(extra or []), *args.overrides])


def emit_json(payload: dict[str, Any]) -> None:
    """Exactly one JSON object on stdout."""
    sys.stdout.write(json.dumps(payload, sort_keys=True) + "\n")
    sys.stdout.flush()


def machine() -> dict[str, Any]:
    """Names the machine a figure was measured on."""
    import os

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }
