"""Subcommands whose issue has not landed yet: they say which issue owns them and exit 2."""

from __future__ import annotations

import argparse

from tools.errors import UsageError

OWNERS: dict[str, str] = {
    "hal": "issue 8 (real DAQ and digital-I/O drivers)",
}


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    raise UsageError(f"not available yet: it arrives with {OWNERS[args.command]}")
