"""`robot3 log export`: one CSV per topic, for spreadsheets and pandas.

Every file starts with `log_time_ns`. CDR fields become columns in schema order, an array
`name_0, name_1, ...` (a sequence as wide as its longest instance in the window, shorter ones
leaving empty cells); JSON messages are flattened with dotted names. `/llc/ticks` is unrolled
instead: one row per tick (`llc_ticks.csv`: log_time_ns, tick, valve_mask) and one per analog
sample (`llc_ticks_samples.csv`: tick, channel, raw), which is what analyses of the scheduler need.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcaplog.errors import SchemaError
from mcaplog.reader import iter_run
from mcaplog.runs import RequestError, flatten, topic_file_name, window
from mcaplog.topics import BY_NAME, Topic, decode

TICKS = "/llc/ticks"


@dataclass
class Written:
    topic: str
    file: Path
    rows: int


def export(path: str | Path, out: str | Path, topics: list[str] | None = None,
           start_s: float | None = None, end_s: float | None = None) -> dict[str, Any]:
    if topics is not None:
        unknown = [t for t in topics if t not in BY_NAME]
        if unknown:
            raise RequestError(f"unknown topic(s) {', '.join(unknown)}: see docs/LOGS.md for the catalog")
    t0, start_ns, end_ns = window(path, start_s, end_s)
    by_topic: dict[str, list[tuple[int, dict[str, Any]]]] = {t: [] for t in topics or ()}
    skipped: dict[str, int] = {}
    for m in iter_run(path, topics=topics, start_ns=start_ns, end_ns=end_ns):
        topic = BY_NAME.get(m.topic)
        if topic is None:
            skipped[m.topic] = skipped.get(m.topic, 0) + 1
            continue
        try:
            decoded = decode(topic, m.data)
        except SchemaError:
            skipped[m.topic] = skipped.get(m.topic, 0) + 1
            continue
        by_topic.setdefault(m.topic, []).append((m.log_time_ns, decoded))
    directory = Path(out)
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Written] = []
    for name, rows in sorted(by_topic.items()):
        topic = BY_NAME[name]
        if name == TICKS:
            written.extend(_write_ticks(directory, rows))
        else:
            written.append(_write_topic(directory, topic, rows))
    return {
        "path": str(path), "out": str(directory), "t0_ns": t0, "start_ns": start_ns, "end_ns": end_ns,
        "files": [{"topic": w.topic, "file": str(w.file), "rows": w.rows} for w in written],
        "skipped": skipped,
    }


def _columns(topic: Topic, rows: list[tuple[int, dict[str, Any]]]) -> list[tuple[str, int | None]]:
    """(field, width) per field; width None for a scalar."""
    if topic.message is None:
        return []
    cols: list[tuple[str, int | None]] = []
    for f in topic.message.fields:
        if f.length is None:
            cols.append((f.name, None))
        elif f.length > 0:
            cols.append((f.name, f.length))
        else:
            cols.append((f.name, max((len(d[f.name]) for _, d in rows), default=0)))
    return cols


def _write_topic(directory: Path, topic: Topic, rows: list[tuple[int, dict[str, Any]]]) -> Written:
    path = directory / f"{topic_file_name(topic.name)}.csv"
    with path.open("w", newline="") as stream:
        out = csv.writer(stream)
        if topic.message is not None:
            cols = _columns(topic, rows)
            header = ["log_time_ns"]
            for name, width in cols:
                header.extend([name] if width is None else [f"{name}_{i}" for i in range(width)])
            out.writerow(header)
            for t, d in rows:
                line: list[Any] = [t]
                for name, width in cols:
                    if width is None:
                        line.append(d[name])
                    else:
                        values = list(d[name])
                        line.extend(values + [""] * (width - len(values)))
                out.writerow(line)
        else:
            flat = [(t, flatten(d)) for t, d in rows]
            keys: dict[str, None] = {}
            for _, d in flat:
                keys.update(dict.fromkeys(d))
            out.writerow(["log_time_ns", *keys])
            for t, d in flat:
                out.writerow([t, *(_cell(d.get(k, "")) for k in keys)])
    return Written(topic.name, path, len(rows))


def _cell(value: Any) -> Any:
    return "" if value is None else value


def _write_ticks(directory: Path, rows: Iterable[tuple[int, dict[str, Any]]]) -> list[Written]:
    ticks_path = directory / "llc_ticks.csv"
    samples_path = directory / "llc_ticks_samples.csv"
    n_ticks = n_samples = 0
    with ticks_path.open("w", newline="") as ts, samples_path.open("w", newline="") as ss:
        ticks, samples = csv.writer(ts), csv.writer(ss)
        ticks.writerow(["log_time_ns", "tick", "valve_mask"])
        samples.writerow(["tick", "channel", "raw"])
        for t, frame in rows:
            first = frame["first_tick"]
            for i, mask in enumerate(frame["valve_mask"]):
                ticks.writerow([t, first + i, mask])
            n_ticks += len(frame["valve_mask"])
            for ch, raw, off in zip(frame["adc_channel"], frame["adc_raw"], frame["adc_tick"], strict=False):
                samples.writerow([first + off, ch, raw])
                n_samples += 1
    return [Written(TICKS, ticks_path, n_ticks), Written(TICKS, samples_path, n_samples)]
