"""`robot3 sweep`'s results: runs.csv (one row per run), summary.csv (one per grid point) and
summary.png, from rows alone (pure but for the files), so a resumed sweep's summary counts the
rows of earlier invocations exactly like its own.

runs.csv: `run` (its identity: the grid values and the seed), one column per swept key (the
value as TOML text), `seed`, one per figure the scenario's judge declares (`hlc.figures`:
numbers in full precision, true/false, lists and tables as JSON, empty when the run did not
give it), `other_figures` (JSON: any the judge gave without declaring), then `wall_s`,
`calibrate_s`, `cpu_s` (the run's CPU time on its worker), `worker` (what differs between two
engines' runs of one spec, TIMING) and `error` (empty for a run that ran). Rows are appended
as runs finish and the file is put in the spec's order when the sweep ends or stops.

summary.csv, per grid point: `runs` (finished, error-free), `failed`, `falls`, `success_rate`
(of the finished runs), then `NAME_median` and `NAME_worst` of each figure the judge marks with
a worse end (the largest of an error, the smallest of a distance), over the runs that gave it.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import statistics
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from hlc.figures import MAX, MIN
from hlc.judges import JUDGES
from tools.errors import UsageError
from tools.sweep_run import RunResult
from tools.sweep_spec import SweepSpec, toml_value

RUNS, SUMMARY, PLOT = "runs.csv", "summary.csv", "summary.png"
TIMING = ("wall_s", "calibrate_s", "cpu_s", "worker")
OTHER = "other_figures"


def run_columns(spec: SweepSpec) -> list[str]:
    return ["run", *spec.swept, "seed", *JUDGES[spec.scenario].FIGURES, OTHER, *TIMING, "error"]


def cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | dict | tuple):
        return json.dumps(value, sort_keys=True)
    return str(value)


def row_of(spec: SweepSpec, values: Sequence[tuple[str, Any]], seed: int,
           result: RunResult) -> dict[str, str]:
    declared = JUDGES[spec.scenario].FIGURES
    other = {k: v for k, v in result.figures.items() if k not in declared}
    row = {"run": result.key, **{k: toml_value(v) for k, v in values}, "seed": str(seed)}
    row.update({k: cell(result.figures.get(k)) for k in declared})
    row.update({OTHER: cell(other) if other else "", "wall_s": f"{result.wall_s:.3f}",
                "calibrate_s": f"{result.calibrate_s:.3f}", "cpu_s": f"{result.cpu_s:.3f}",
                "worker": result.worker, "error": result.error})
    return row


class RunsFile:
    """runs.csv, appended to as runs finish (flushed: Ctrl-C or a crash keeps every finished
    row). `resume`: the rows already there are kept (those with an error are dropped, to run
    again) and their runs skipped; without it a DIR holding runs.csv is refused."""

    def __init__(self, out: Path, columns: list[str], resume: bool) -> None:
        self.path, self.columns = out / RUNS, columns
        self.rows: dict[str, dict[str, str]] = {}  # run -> row, every row the file holds
        if self.path.exists() and resume:
            self.rows = {r["run"]: r for r in read_rows(self.path, columns) if not r["error"]}
        elif self.path.exists() and _holds_rows(self.path):
            # (a file of no rows, a sweep stopped before its first run finished, has nothing to lose)
            raise UsageError(f"--out {out}: already holds {RUNS} (give --resume to go on with it, "
                             "or a new DIR)")
        self.kept = set(self.rows)
        self._write_all(list(self.rows.values()))
        self._file = self.path.open("a", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._file, columns, lineterminator="\n")

    def add(self, row: dict[str, str]) -> None:
        self.rows[row["run"]] = row
        self._writer.writerow(row)
        self._file.flush()

    def finish(self, order: Sequence[str]) -> list[dict[str, str]]:
        """The file rewritten in the spec's `order` (rows of runs the spec no longer asks for,
        after a grid was edited, at the end); the rows of the planned runs, in order."""
        self._file.close()
        rank = {key: i for i, key in enumerate(order)}
        rows = sorted(self.rows.values(), key=lambda r: rank.get(r["run"], len(rank)))
        self._write_all(rows)
        return [r for r in rows if r["run"] in rank]

    def _write_all(self, rows: Iterable[dict[str, str]]) -> None:
        write_atomic(self.path, csv_text(self.columns, rows))


def _holds_rows(path: Path) -> bool:
    with path.open(encoding="utf-8") as f:
        return sum(1 for line in f if line.strip()) > 1


def read_rows(path: Path, columns: list[str]) -> list[dict[str, str]]:
    """runs.csv's complete rows; refused when its columns are not this spec's."""
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header != columns:
            raise UsageError(f"{path}: its columns are not this spec's (another scenario or grid keys?): "
                             "use a new --out DIR")
        return [dict(zip(columns, r, strict=True)) for r in reader if len(r) == len(columns)]


def csv_text(columns: list[str], rows: Iterable[dict[str, str]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _number(text: str) -> float | None:
    if text in ("", "true", "false"):
        return None
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def summary_columns(spec: SweepSpec) -> list[str]:
    cols = [*spec.swept, "runs", "failed", "falls", "success_rate"]
    for name in summarised(spec):
        cols += [f"{name}_median", f"{name}_worst"]
    return cols


def summarised(spec: SweepSpec) -> list[str]:
    return [k for k, worst in JUDGES[spec.scenario].FIGURES.items() if worst in (MAX, MIN)]


def group(rows: Sequence[dict[str, str]], keys: Sequence[str]) -> dict[tuple[str, ...], list[dict[str, str]]]:
    out: dict[tuple[str, ...], list[dict[str, str]]] = {}
    for r in rows:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out


def stats(spec: SweepSpec, rows: Sequence[dict[str, str]]) -> dict[str, Any]:
    """One group's figures (see the module doc)."""
    ran = [r for r in rows if not r["error"]]
    successes = sum(r["success"] == "true" for r in ran)
    out: dict[str, Any] = {"runs": len(ran), "failed": len(rows) - len(ran),
                           "falls": sum(r["fell"] == "true" for r in ran),
                           "success_rate": successes / len(ran) if ran else None}
    figures = JUDGES[spec.scenario].FIGURES
    for name in summarised(spec):
        got = [v for v in (_number(r[name]) for r in ran) if v is not None]
        out[f"{name}_median"] = statistics.median(got) if got else None
        out[f"{name}_worst"] = (max(got) if figures[name] == MAX else min(got)) if got else None
    return out


def summary(spec: SweepSpec, rows: Sequence[dict[str, str]]) -> list[dict[str, Any]]:
    """Per grid point, in the spec's order (points with no row yet: runs 0)."""
    by_point = group(rows, spec.swept)
    out = []
    for values in spec.points():
        point = tuple(toml_value(v) for _, v in values)
        out.append({**dict(zip(spec.swept, point, strict=True)), **stats(spec, by_point.get(point, []))})
    return out


def write_summary(spec: SweepSpec, table: list[dict[str, Any]], out: Path) -> None:
    def fmt(v: Any) -> str:
        return f"{v:.6g}" if isinstance(v, float) else cell(v)

    write_atomic(out / SUMMARY, csv_text(summary_columns(spec),
                                         ({k: fmt(v) for k, v in r.items()} for r in table)))


def plot(spec: SweepSpec, rows: Sequence[dict[str, str]], path: Path) -> None:
    """The success rate and `plot_figure`'s median against the first swept key, one line per
    value of the second (the others pooled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = spec.swept
    first = keys[0] if keys else None
    xs = [toml_value(v) for v in dict(spec.grid)[first]] if first else [""]
    numeric = [_number(x) for x in xs]
    at = numeric if all(v is not None for v in numeric) else list(range(len(xs)))
    second = keys[1] if len(keys) > 1 else None
    lines = [toml_value(v) for v in dict(spec.grid)[second]] if second else [None]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for line in lines:
        rate, fig_y = [], []
        for x in xs:
            sel = [r for r in rows
                   if (first is None or r[first] == x) and (second is None or r[second] == line)]
            s = stats(spec, sel)
            rate.append(math.nan if s["success_rate"] is None else 100.0 * s["success_rate"])
            median = s[f"{spec.plot_figure}_median"]
            fig_y.append(math.nan if median is None else median)
        label = None if line is None else f"{second} = {line}"
        top.plot(at, rate, marker="o", label=label)
        bottom.plot(at, fig_y, marker="o", label=label)
    top.set_ylabel("success rate (%)")
    top.set_ylim(-5, 105)
    bottom.set_ylabel(f"{spec.plot_figure} (median)")
    bottom.set_xlabel(first or "(one grid point)")
    bottom.set_xticks(at, xs)
    top.set_title(f"robot3 sweep: {spec.scenario}, {spec.duration_s:g} s, {spec.seeds} seed(s) a point")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        if second:
            ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
