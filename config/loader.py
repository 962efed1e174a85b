"""Turn TOML text into the typed, frozen config objects of `config.schema`.

The loader walks the dataclass fields and checks each value's type as it goes, so a
wrong value is reported with its dotted key and the file it came from. Unknown keys are
an error (a typo must never silently fall back to a default). `--set a.b=c` overrides are
applied to the raw TOML tree before validation, so they are checked exactly like the file.
"""

from __future__ import annotations

import copy
import dataclasses
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from config.errors import ConfigError

T = TypeVar("T")

PACKAGED_CONFIG = "robot3.toml"
# path keys whose relative value is taken from the folder of the config file that gives it
# (a --set value: from the working directory, where the user typing it is); the loaded
# config holds them absolute, so the run's logged config names the file it used
PATH_KEYS = (("hlc", "ik", "weights"),)


def packaged_config_text() -> str:
    """The text of the packaged `config/robot3.toml`."""
    return resources.files("config").joinpath(PACKAGED_CONFIG).read_text(encoding="utf-8")


def packaged_config_dir() -> Path:
    """The folder of the packaged `config/robot3.toml` (and the files it names, e.g. the IK
    network `robot3_ik.json`)."""
    return Path(str(resources.files("config")))


def parse_override(item: str, source: str = "--set") -> tuple[list[str], Any]:
    """Split `a.b.c=value` into its key path and a TOML-typed value.

    The value is read as a TOML value (`3`, `1.5`, `true`, `"x"`, `[1, 2]`); anything that
    does not parse as TOML is taken as a bare string, so `--set llc.pulse_scheme=pfm` works.
    """
    if "=" not in item:
        raise ConfigError(source, item, "an override must look like dotted.key=value")
    key, _, text = item.partition("=")
    key = key.strip()
    path = key.split(".")
    if not key or any(not part for part in path):
        raise ConfigError(source, key or item, "empty key or empty part in the dotted key")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return path, value


def apply_override(tree: dict[str, Any], path: list[str], value: Any, source: str) -> None:
    """Set `value` at `path` inside a raw TOML tree; list elements are addressed by index."""
    node: Any = tree
    dotted = ".".join(path)
    for depth, part in enumerate(path[:-1]):
        node = _child(node, part, dotted, source, depth)
    last = path[-1]
    if isinstance(node, list):
        index = _index(node, last, dotted, source)
        node[index] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ConfigError(source, dotted, f"'{'.'.join(path[:-1])}' is not a table")


def _child(node: Any, part: str, dotted: str, source: str, depth: int) -> Any:
    if isinstance(node, list):
        return node[_index(node, part, dotted, source)]
    if not isinstance(node, dict):
        raise ConfigError(source, dotted, f"'{part}' is below a value that is not a table")
    if part not in node:
        node[part] = {}
    return node[part]


def _index(node: list[Any], part: str, dotted: str, source: str) -> int:
    try:
        index = int(part)
    except ValueError:
        raise ConfigError(source, dotted, f"'{part}' must be a list index here") from None
    if not 0 <= index < len(node):
        raise ConfigError(source, dotted, f"index {index} is outside 0..{len(node) - 1}")
    return index


_SCHEMAS: dict[type, tuple[dict[str, Any], dict[str, dataclasses.Field[Any]]]] = {}


def _schema_of(cls: type) -> tuple[dict[str, Any], dict[str, dataclasses.Field[Any]]]:
    """A config class's resolved field types and its fields: once a process. Resolving the
    string annotations (`typing.get_type_hints`) was half of every config's build (8 CPU-s of
    one test suite); the classes never change."""
    schema = _SCHEMAS.get(cls)
    if schema is None:
        schema = _SCHEMAS[cls] = (typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls)})
    return schema


def build(cls: type[T], data: Any, source: str, key: str = "") -> T:
    """Build the frozen dataclass `cls` from a raw TOML table, checking every field."""
    if not isinstance(data, Mapping):
        raise ConfigError(source, key or "(top)", f"expected a table, got {_kind(data)}")
    hints, fields = _schema_of(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = _join(key, unknown[0])
        raise ConfigError(source, where, f"unknown key (known here: {', '.join(sorted(fields))})")
    values: dict[str, Any] = {}
    for name, field in fields.items():
        sub = _join(key, name)
        if name in data:
            values[name] = _convert(hints[name], data[name], source, sub)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(source, sub, "missing required key")
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(source, key or "(top)", str(exc)) from None


def _convert(hint: Any, value: Any, source: str, key: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return build(hint, value, source, key)
    if origin is typing.Literal:
        if value not in args:
            choices = ", ".join(repr(a) for a in args)
            raise ConfigError(source, key, f"{value!r} is not one of {choices}")
        return value
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        errors = []
        for arm in args:
            if arm is type(None):
                continue
            try:
                return _convert(arm, value, source, key)
            except ConfigError as exc:
                errors.append(exc.reason)
        raise ConfigError(source, key, " / ".join(errors))
    if origin is tuple:
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise ConfigError(source, key, f"expected a list, got {_kind(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(
                _convert(args[0], item, source, f"{key}.{i}") for i, item in enumerate(value)
            )
        if len(value) != len(args):
            raise ConfigError(source, key, f"expected {len(args)} items, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, source, f"{key}.{i}") for i, (a, v) in pairs)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {_kind(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {_kind(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, f"expected a number, got {_kind(value)}")
        result = float(value)
        if result != result or result in (float("inf"), float("-inf")):
            raise ConfigError(source, key, "expected a finite number")
        return result
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {_kind(value)}")
        return value
    raise ConfigError(source, key, f"the loader cannot read type {hint!r}")  # a schema bug


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list):
        return "a list"
    return f"{type(value).__name__} {value!r}"


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def read_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "(syntax)", str(exc)) from None


_PACKAGED_TREE: list[dict[str, Any]] = []


def _packaged_tree() -> dict[str, Any]:
    """The packaged file's tree, its paths resolved: parsed once a process (two thirds of a
    config's build was the TOML parser's; callers get a deep copy, which overrides then edit)."""
    if not _PACKAGED_TREE:
        tree = read_toml(packaged_config_text(), f"<packaged {PACKAGED_CONFIG}>")
        resolve_paths(tree, packaged_config_dir())
        _PACKAGED_TREE.append(tree)
    return _PACKAGED_TREE[0]


def load_tree(path: str | Path | None, overrides: Sequence[str]) -> tuple[dict[str, Any], str]:
    """The raw TOML tree of a file (or the packaged default) with overrides applied, and the
    relative paths of `PATH_KEYS` made absolute: a file's from the file's folder, an
    override's from the working directory."""
    if path is None:
        source = f"<packaged {PACKAGED_CONFIG}>"
        tree = copy.deepcopy(_packaged_tree())
    else:
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(source, "(file)", f"cannot read: {exc.strerror}") from None
        tree = read_toml(text, source)
        resolve_paths(tree, Path(path).absolute().parent)
    for item in overrides:
        where = f"{source} (--set {item})"
        key_path, value = parse_override(item, where)
        apply_override(tree, key_path, value, where)
        resolve_paths(tree, Path.cwd(), key_path)
    return tree, source


def resolve_paths(tree: dict[str, Any], folder: Path, below: Sequence[str] = ()) -> None:
    """Make the relative path strings of `PATH_KEYS` (only those at or below the key `below`)
    absolute from `folder`. A key that is missing, empty ("" = none) or not a string is left
    as it is (`build` reports a wrong type, naming the key)."""
    for key in PATH_KEYS:
        n = min(len(below), len(key))
        if tuple(below[:n]) != key[:n]:
            continue
        node: Any = tree
        for part in key[:-1]:
            node = node.get(part) if isinstance(node, dict) else None
        value = node.get(key[-1]) if isinstance(node, dict) else None
        if isinstance(value, str) and value and "\0" not in value and not Path(value).is_absolute():
            node[key[-1]] = str(folder / value)
