"""`robot3 sweep`'s spec (a TOML file) and the runs it asks for, checked whole before any starts.

    scenario = "walk"            # a scenario with figures (hlc.judges.JUDGES; not teleop)
    duration_s = 20.0
    seeds = 3                    # runs per grid point: run seeds 0, 1, 2
    calibrate = false            # each run first calibrates its own valves (or a [grid] key)
    plot_figure = "travel_m"     # a figure of the scenario (default: its judge's PRIMARY)
    log = false                  # each run's logs under DIR/logs/ (DIR must be the workers' too)
    [grid]                       # key = list of values; the product of all lists
    "sim.valve_variability" = [0.0, 0.2, 0.4, 0.6]
    calibrate = [false, true]
    [set]                        # overrides for every run
    "llc.pulse_scheme" = "simple"

Keys of [grid] and [set] are config keys as `--set` takes them, quoted (`"sim.x" = ...`) or as
TOML tables (`[grid.sim]`, `x = [...]`): both are flattened to dotted keys. No [grid]: one
point. Every value is checked by the config loader itself (`config.load_config`, as `--set`
would give it) — each value alone, so the error names the spec's key, then every point whole —
and every problem is a UsageError naming the key, before anything runs.

A run's seed s derives every seed key of the config schema (every int field named `seed`,
found by walking `Robot3Config`: `rig.seed`, `sim.seed`, `sim.pneumatics.seed`,
`sim.sensors.seed` today, and any added later): the key's seed is the first 8 bytes of
SHA-256 of "robot3 sweep {s} {key}", big-endian, shifted right by one (0..2**63-1, the
schema's range). Runs with the same s at different grid points thus draw the same valves,
noise and contact (common random numbers: a difference between points is the point's, not
the draw's); a seed key in [set] or [grid] is refused. (The emulated line's own seeds matter
only with a byte error rate, which sweeps do not use.)
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from config import ConfigError, Robot3Config, load_config
from hlc.figures import MAX, MIN
from hlc.judges import JUDGES
from hlc.posture_scenarios import scenario_overrides
from tools.errors import UsageError

CALIBRATE = "calibrate"  # the one [grid] key that is not a config key
# scenarios whose commands come from a person at the wheel: in a lockstep run nobody drives them
DRIVEN_BY_A_PERSON = frozenset({"teleop"})
TOP_KEYS = ("scenario", "duration_s", "seeds", "grid", "set", CALIBRATE, "plot_figure", "log")
MAX_RUNS = 100_000
MAX_DURATION_S = 7 * 24 * 3600.0


@dataclass(frozen=True)
class SweepSpec:
    source: str  # the file, for messages
    scenario: str
    duration_s: float
    seeds: int
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()  # (key, values) in the file's order
    fixed: tuple[tuple[str, Any], ...] = ()  # [set]
    calibrate: bool = False  # when not a [grid] key
    plot_figure: str = ""
    log: bool = False

    @property
    def swept(self) -> tuple[str, ...]:
        return tuple(key for key, _ in self.grid)

    def points(self) -> list[tuple[tuple[str, Any], ...]]:
        """Every grid point: (key, value) per swept key, the first key's values outermost."""
        keys = self.swept
        combos = itertools.product(*(values for _, values in self.grid))
        return [tuple(zip(keys, combo, strict=True)) for combo in combos]


@dataclass(frozen=True)
class RunTask:
    """One run as a worker gets it: the config already built and checked here."""

    key: str  # the run's identity in runs.csv: its grid values and seed
    values: tuple[tuple[str, Any], ...]
    seed: int
    calibrate: bool
    cfg: Robot3Config
    scenario: str
    duration_s: float
    log_dir: str | None = None


def toml_value(value: Any) -> str:
    """`value` as TOML text (what `--set key=TEXT` reads back to the same value)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"not a TOML value: {value!r}")


def run_key(values: Sequence[tuple[str, Any]], seed: int) -> str:
    return ",".join([*(f"{k}={toml_value(v)}" for k, v in values), f"seed={seed}"])


def seed_keys(cls: type = Robot3Config, prefix: str = "") -> tuple[str, ...]:
    """Every int field named `seed` of the schema, dotted, walking nested dataclasses."""
    found: list[str] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint, dotted = hints[f.name], f"{prefix}{f.name}"
        if f.name == "seed" and hint is int:
            found.append(dotted)
        elif dataclasses.is_dataclass(hint) and isinstance(hint, type):
            found.extend(seed_keys(hint, dotted + "."))
    return tuple(found)


def derived_seed(run_seed: int, key: str) -> int:
    digest = hashlib.sha256(f"robot3 sweep {run_seed} {key}".encode()).digest()
    return int.from_bytes(digest[:8], "big") >> 1


def with_seeds(cfg: Robot3Config, run_seed: int) -> Robot3Config:
    """`cfg` with every seed key derived from `run_seed` (replaced field by field: each
    dataclass's own checks run again)."""
    for key in seed_keys():
        cfg = replace_key(cfg, key.split("."), derived_seed(run_seed, key))
    return cfg


def replace_key(obj: Any, path: Sequence[str], value: Any) -> Any:
    if len(path) == 1:
        return dataclasses.replace(obj, **{path[0]: value})
    return dataclasses.replace(obj, **{path[0]: replace_key(getattr(obj, path[0]), path[1:], value)})


def _flatten(table: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        out.extend(_flatten(v, key) if isinstance(v, dict) else [(key, v)])
    return out


def parse_spec(text: str, source: str) -> SweepSpec:
    """The spec's own shape (the config's values are `plan_runs`'s to check)."""
    def bad(key: str, why: str) -> UsageError:
        return UsageError(f"{source}: {key}: {why}")

    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{source}: not TOML: {exc}") from None
    for key in raw:
        if key not in TOP_KEYS:
            raise bad(key, f"unknown key (known: {', '.join(TOP_KEYS)})")
    for key in ("scenario", "duration_s", "seeds"):
        if key not in raw:
            raise bad(key, "missing required key")
    scenario = raw["scenario"]
    sweepable = [name for name in JUDGES if name not in DRIVEN_BY_A_PERSON]
    if scenario not in sweepable:
        raise bad("scenario", f"{scenario!r} has no figures to sweep (one of {', '.join(sweepable)})")
    duration = raw["duration_s"]
    number = isinstance(duration, int | float) and not isinstance(duration, bool)
    if not number or not 0 < duration <= MAX_DURATION_S:
        raise bad("duration_s", f"{duration!r}: must be a number of seconds, > 0 and at most a week")
    seeds = raw["seeds"]
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= MAX_RUNS:
        raise bad("seeds", f"{seeds!r}: must be a whole number of runs per point, 1..{MAX_RUNS}")
    for key in (CALIBRATE, "log"):
        if key in raw and not isinstance(raw[key], bool):
            raise bad(key, f"{raw[key]!r}: expected true or false")
    grid, fixed = raw.get("grid", {}), raw.get("set", {})
    for key, table in (("grid", grid), ("set", fixed)):
        if not isinstance(table, dict):
            raise bad(key, "expected a table ([grid] / [set])")
    swept = _flatten(grid)
    seeded = set(seed_keys())
    for key, values in swept:
        if not isinstance(values, list) or not values:
            raise bad(f"grid.{key}", "expected a non-empty list of values" if isinstance(values, list)
                      else f"expected a list of values, got {values!r}")
        if len({toml_value(v) for v in values}) != len(values):
            raise bad(f"grid.{key}", "a value is given twice")
        if key == CALIBRATE and not all(isinstance(v, bool) for v in values):
            raise bad("grid.calibrate", "values must be true or false")
        if key in seeded:
            raise bad(f"grid.{key}", "seeds are derived from the run's seed (`seeds`), not swept")
    set_keys = _flatten(fixed)
    for key, _ in set_keys:
        if key in seeded:
            raise bad(f"set.{key}", "seeds are derived from the run's seed (`seeds`), not set")
        if key in dict(swept):
            raise bad(f"set.{key}", "also in [grid]")
        if key == CALIBRATE:
            raise bad("set.calibrate", "calibrate is a top-level key (or a [grid] key), not a config key")
    if CALIBRATE in raw and CALIBRATE in dict(swept):
        raise bad(CALIBRATE, "given both at the top and in [grid]")
    judge = JUDGES[scenario]
    plot_figure = raw.get("plot_figure", judge.PRIMARY)
    plottable = sorted(k for k, worst in judge.FIGURES.items() if worst in (MAX, MIN))
    if plot_figure not in plottable:
        raise bad("plot_figure", f"{plot_figure!r} is not a figure of {scenario} that can be plotted "
                  f"(one of {', '.join(plottable)})")
    runs = seeds * math.prod(len(v) for _, v in swept)
    if runs > MAX_RUNS:
        raise bad("grid", f"{runs} runs: at most {MAX_RUNS}")
    return SweepSpec(source, scenario, float(duration), seeds, tuple((k, tuple(v)) for k, v in swept),
                     tuple(set_keys), bool(raw.get(CALIBRATE, False)), plot_figure,
                     bool(raw.get("log", False)))


def read_spec(path: str) -> SweepSpec:
    """The spec at `path`, or the packaged example of that name (`valve_spread`)."""
    p = Path(path)
    if not p.exists():
        from importlib import resources

        packaged = resources.files("tools").joinpath("sweeps", f"{path}.toml")
        if "/" not in path and packaged.is_file():
            return parse_spec(packaged.read_text(encoding="utf-8"), f"<packaged sweeps/{path}.toml>")
        examples = ", ".join(packaged_examples())
        raise UsageError(f"{path}: no such spec file (nor a packaged example: {examples})")
    try:
        return parse_spec(p.read_text(encoding="utf-8"), str(p))
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read: {exc}") from None


def packaged_examples() -> list[str]:
    from importlib import resources

    folder = resources.files("tools").joinpath("sweeps")
    return sorted(f.name.removesuffix(".toml") for f in folder.iterdir() if f.name.endswith(".toml"))


def plan_runs(spec: SweepSpec, config_path: str | None, cli_overrides: Sequence[str],
              out: Path | None = None) -> list[RunTask]:
    """Every run of the sweep in order (point by point, seeds innermost), each config built by
    the config loader from: the scenario's needs, [set], the point's values, the command
    line's --set (last, as everywhere; never a swept or a seed key), then the derived seeds."""
    base = list(scenario_overrides(spec.scenario))
    swept_or_seeded = {*spec.swept, *seed_keys()}
    for item in cli_overrides:
        key = item.partition("=")[0].strip()
        if key in swept_or_seeded:
            how = "swept by the spec" if key in spec.swept else "derived from the run's seed"
            raise UsageError(f"--set {item}: {key} is {how}")

    def load(items: list[str], where: str, key: str) -> Robot3Config:
        try:
            return load_config(config_path, [*base, *items, *cli_overrides])
        except ConfigError as exc:
            named = "" if exc.key == key else f" ({exc.key})"
            raise UsageError(f"{spec.source}: {where}{named}: {exc.reason}") from None

    fixed = [f"{k}={toml_value(v)}" for k, v in spec.fixed]
    for (k, v), item in zip(spec.fixed, fixed, strict=True):  # each alone: the error names its key
        load([item], f"set.{k} = {toml_value(v)}", k)
    for k, values in spec.grid:
        if k != CALIBRATE:
            for v in values:
                load([*fixed, f"{k}={toml_value(v)}"], f"grid.{k} = {toml_value(v)}", k)
    tasks = []
    for values in spec.points():
        items = [f"{k}={toml_value(v)}" for k, v in values if k != CALIBRATE]
        where = "grid point " + (", ".join(items) or "(the one point)")
        cfg = load([*fixed, *items], where, "")
        if cfg.llc.hal != "sim":
            raise UsageError(f"{spec.source}: {where}: llc.hal: {cfg.llc.hal!r}: a sweep judges the "
                             "simulated plant's truth (llc.hal = \"sim\")")
        calibrate = bool(dict(values).get(CALIBRATE, spec.calibrate))
        for seed in range(spec.seeds):
            key = run_key(values, seed)
            log_dir = None if out is None or not spec.log else str(out / "logs" / _slug(key))
            tasks.append(RunTask(key, values, seed, calibrate, with_seeds(cfg, seed), spec.scenario,
                                 spec.duration_s, log_dir))
    return tasks


def _slug(key: str) -> str:
    return "".join(c if c.isalnum() or c in "._=-," else "_" for c in key)
