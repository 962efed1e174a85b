"""`robot3`: the one console script. Each subcommand lives in its own module with
`add_arguments(parser)` and `run(args) -> int`; this file only wires them up and turns
errors into one readable line (exit 2 for usage/config errors, 1 for runtime failures;
a traceback only with -v)."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
import traceback
from collections.abc import Sequence
from typing import Protocol, cast

from config.errors import ConfigError
from hal.errors import HalCapabilityError, HalUnavailableError
from hlc.ik.network import NetworkFileError
from llc.control.valve_curve import ValveCurveError
from llc.load_cell_stand import StandError
from protocol.auth import AuthKeyError
from tools.errors import UsageError

# name -> (module, one-line help). Modules are imported only when their command runs (`main`).
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("tools.sim_cmd", "run the LLC against a simulated plant"),
    "llc": ("tools.llc_cmd", "the LLC daemon on a serial port"),
    "hlc": ("tools.hlc_cmd", "the HLC daemon on a serial port"),
    "plant": ("tools.plant_cmd", "the simulated robot as its own process, for an LLC on the plant HAL"),
    "latency-test": ("tools.latency_cmd", "measure the real-time scheduler's tick lateness"),
    "bench": ("tools.bench_cmd", ""),  # "": the module's summary() says (derived from its table)
    "study": ("tools.study_cmd", "reproductions of the seed's studies"),
    "log": ("tools.log_cmd", "inspect, check, export, plot and merge MCAP logs"),
    "replay": ("tools.replay_cmd", "replay a recorded run into the LLC or the HLC"),
    "calibrate": ("tools.calibrate_cmd", "calibrate per-valve curves (on the simulator's valve stand)"),
    "ik": ("tools.ik_cmd", "inverse kinematics tables and network (train, eval)"),
    "hal": ("tools.hal_cmd", "probe a HAL backend, or toggle its outputs one at a time"),
    "sweep": ("tools.sweep_cmd", "many lockstep runs over a grid of overrides and seeds, on Dask"),
}


class CommandModule(Protocol):
    def add_arguments(self, parser: argparse.ArgumentParser, name: str) -> None: ...

    def run(self, args: argparse.Namespace) -> int: ...


def _help_text(module_name: str, help_text: str) -> str:
    if help_text:
        return help_text
    summary = getattr(_load(module_name), "summary", None)
    assert callable(summary), f"{module_name}: COMMANDS gives no help and the module has no summary()"
    return str(summary())


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="PATH", default=None,
                        help="config file (default: the packaged config/robot3.toml)")
    parser.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                        dest="overrides", help="override a config key (repeatable)")
    parser.add_argument("-v", "--verbose", action="store_true", help="tracebacks on errors")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Every command with its arguments; with `only`, every command but only `only`'s
    arguments (no module but that one's is imported: `robot3 llc` does not load the simulator,
    and `robot3 --help`, `only=""`, none but for the help texts)."""
    parser = argparse.ArgumentParser(prog="robot3", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, given_help) in COMMANDS.items():
        help_text = _help_text(module_name, given_help)
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        _common(cmd)
        cmd.set_defaults(module=module_name)
        if only is None or only == name:
            _load(module_name).add_arguments(cmd, name)
    return parser


def _command_in(argv: Sequence[str]) -> str:
    """The command `argv` names ("" for none: the parser then says what is wrong). The top
    level has no option but --help, so the command is the first word that is not one."""
    first = next((a for a in argv if not a.startswith("-")), "")
    return first if first in COMMANDS else ""


def _load(module_name: str) -> CommandModule:
    return cast(CommandModule, importlib.import_module(module_name))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(only=_command_in(argv))
    args = parser.parse_args(argv)
    verbose = bool(getattr(args, "verbose", False))
    try:
        return _load(args.module).run(args)
    except KeyboardInterrupt:
        print("robot3: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`robot3 log info RUN | head`): not an error of ours; stdout is
        # pointed at /dev/null so the interpreter's final flush does not complain either
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (ConfigError, UsageError, HalCapabilityError, HalUnavailableError, AuthKeyError,
            ValveCurveError, StandError, NetworkFileError) as exc:
        # the config's fault, or a file it names (a valve curve, an IK network, a stand setup)
        if verbose:
            traceback.print_exc()
        print(f"robot3 {args.command}: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        if verbose:
            traceback.print_exc()
        print(f"robot3 {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
