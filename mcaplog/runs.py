"""What the log tools share about a run: which process wrote a file, its files in rotation order,
the run's time window, joint names, and flattening messages into named scalar columns."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcaplog.errors import LogError
from mcaplog.reader import iter_file, log_files, read_metadata
from mcaplog.topics import Topic

_NAME = re.compile(r"^(?P<process>[A-Za-z0-9_]+?)(?:-(?P<index>\d{3,}))?\.mcap$")
NS = 1_000_000_000


def file_process(path: Path) -> tuple[str, int]:
    """(process, rotation index) from a file name like `llc.mcap` or `llc-002.mcap`; a file named
    otherwise counts as its own process, so it is still read (just not grouped)."""
    m = _NAME.match(path.name)
    if m is None:
        return path.stem, 0
    return m.group("process"), int(m.group("index") or 0)


def files_by_process(path: str | Path) -> dict[str, list[Path]]:
    """The run's files grouped per process in writing order. Sorting by name would put
    `llc-001.mcap` before `llc.mcap`, which was written first."""
    groups: dict[str, list[tuple[int, Path]]] = {}
    for f in log_files(path):
        process, index = file_process(f)
        groups.setdefault(process, []).append((index, f))
    return {p: [f for _, f in sorted(items)] for p, items in sorted(groups.items())}


def first_log_time(path: str | Path) -> int | None:
    """The run's first message time over every file and topic (None for an empty run)."""
    first: int | None = None
    for f in log_files(path):
        for m in iter_file(f):
            first = m.log_time_ns if first is None else min(first, m.log_time_ns)
    return first


def window(path: str | Path, start_s: float | None,
           end_s: float | None) -> tuple[int, int | None, int | None]:
    """(t0, start_ns, end_ns): the run's first message time and the absolute window for
    --start/--end given in seconds from it."""
    t0 = first_log_time(path)
    if t0 is None:
        t0 = 0
    start = None if start_s is None else t0 + round(start_s * NS)
    end = None if end_s is None else t0 + round(end_s * NS)
    return t0, start, end


def metadata_of(path: str | Path, process: str | None = None) -> dict[str, dict[str, str]]:
    """The metadata records of a file or run directory (the first file that has each name
    wins), or of one process's files only: the processes' clocks differ."""
    return read_metadata(log_files(path) if process is None else files_by_process(path).get(process, []))


ConfigSource = Callable[[], Any]  # returns a config.Robot3Config


def _joints(metadata: dict[str, dict[str, str]],
            fallback: ConfigSource | None = None) -> list[dict[str, Any]]:
    """The joints in config order: from the run's recorded config when it has them (the run may
    have used another config than the one installed now), else `fallback()` (the command's
    --config/--set), else the packaged config."""
    text = metadata.get("robot3.config", {}).get("json")
    if text:
        try:
            joints = json.loads(text)["robot"]["joints"]
            if joints and all(isinstance(j, dict) and "name" in j for j in joints):
                return list(joints)
        except (ValueError, KeyError, TypeError):
            pass
    import dataclasses

    from config import load_config

    cfg = fallback() if fallback is not None else load_config()
    return [dataclasses.asdict(j) for j in cfg.robot.joints]


def joint_names(metadata: dict[str, dict[str, str]], fallback: ConfigSource | None = None) -> list[str]:
    return [str(j["name"]) for j in _joints(metadata, fallback)]


def valve_owners(metadata: dict[str, dict[str, str]], fallback: ConfigSource | None = None) -> dict[int, str]:
    """valve -> 'joint ext' / 'joint flex', for labelling valve rows."""
    out: dict[int, str] = {}
    for j in _joints(metadata, fallback):
        for key, side in (("extensor_valve", "ext"), ("flexor_valve", "flex")):
            if isinstance(j.get(key), int):
                out[j[key]] = f"{j['name']} {side}"
    return out


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested objects -> dotted names; lists -> `name_0, name_1, ...` (so every cell is a scalar)."""
    out: dict[str, Any] = {}
    if isinstance(value, dict):
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out.update(flatten(v, f"{prefix}_{i}"))
    else:
        out[prefix] = value
    return out


def field_value(decoded: dict[str, Any], spec: str) -> Any:
    """A named field of a decoded message: `name`, `name[3]` or a dotted JSON path `link.crc`."""
    m = re.fullmatch(r"(?P<name>[^\[\]]+)(?:\[(?P<index>\d+)\])?", spec.strip())
    if m is None:
        raise RequestError(f"bad field {spec!r}: use name, name[3] or a.b")
    value: Any = decoded
    for part in m.group("name").split("."):
        if not isinstance(value, dict) or part not in value:
            raise KeyError(spec)
        value = value[part]
    if m.group("index") is not None:
        index = int(m.group("index"))
        if not isinstance(value, list) or index >= len(value):
            raise KeyError(spec)
        value = value[index]
    return value


def topic_file_name(topic: str) -> str:
    return topic.strip("/").replace("/", "_") or "root"


class RequestError(LogError):
    """The request names something that cannot be in the log: an unknown topic, field or joint."""


_UNIT = re.compile(r"(?<![\w/])(rad/s|m/s|N m|Pa|rad|m|N|%|counts)(?![\w/])")
_SUFFIX_UNITS = {"_us": "µs", "_ms": "ms", "_ns": "ns", "_s": "s", "_hz": "Hz"}


def field_unit(topic: Topic, name: str) -> str:
    """The unit a field's schema comment names; a field without a comment shares its
    predecessor's (the catalog comments x and leaves y, z to follow it)."""
    base = name.split("[")[0]
    if topic.message is None:
        last = base.split(".")[-1]
        return next((u for s, u in _SUFFIX_UNITS.items() if last.endswith(s)), "")
    unit = ""
    for f in topic.message.fields:
        if f.comment:
            m = _UNIT.search(f.comment)
            unit = m.group(1) if m else ("tick" if "tick" in f.name else "")
        elif "tick" in f.name:
            unit = "tick"
        if f.name == base:
            return unit
    return ""
