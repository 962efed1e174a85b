"""What every subcommand shares: loading the config from --config/--set, printing JSON."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from collections.abc import Callable
from pathlib import Path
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


def check_log_dir(path: str | None, files: tuple[str, ...] = ("llc", "hlc", "sim")) -> Path | None:
    """`--log PATH`: a run directory, created if missing; refused (exit 2) if it is a file or
    already holds one of the logs this command writes (`files`), so a run never overwrites
    another."""
    if path is None:
        return None
    from tools.errors import UsageError

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"--log {path}: not a directory")
    taken = [f"{name}.mcap" for name in files if (p / f"{name}.mcap").exists()]
    if taken:
        raise UsageError(f"--log {path}: already holds {', '.join(taken)} (choose a new run directory)")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--log {path}: {exc.strerror}") from None
    return p


def add_live_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--live", action="store_true",
                        help="serve the run's topics to the Foxglove app over WebSocket on localhost "
                             "(pip install 'robot3[live]'; docs/FOXGLOVE.md)")
    parser.add_argument("--live-port", type=int, default=8765, metavar="PORT",
                        help="the live view's port (default 8765)")


def parse_factor(option: str, text: str, words: tuple[str, ...] = ("max",)) -> float:
    """A speed factor of real time (`--speed 4`, `--rate 0.5`): a positive finite number;
    `words` are the option's other accepted values, named in the error."""
    from tools.errors import UsageError

    try:
        factor = float(text)
    except ValueError:
        raise UsageError(f"{option} {text!r}: expected {', '.join(words)} or a number") from None
    if not factor > 0 or factor == float("inf"):
        raise UsageError(f"{option} {text!r}: the factor must be a positive number")
    return factor
