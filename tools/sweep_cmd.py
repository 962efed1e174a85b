"""`robot3 sweep SPEC.toml --out DIR`: many lockstep runs over a grid of `--set` overrides and
seeds, on a distributed engine, into one table and one plot.

The spec (`tools.sweep_spec`, which documents it and how a run's seed derives every seed) is
checked whole first — every grid point's config built by the config loader — so a bad spec is
refused (exit 2, naming the key) before a run starts. Then every run goes to the engine
(`tools.sweep_engine`: a local Dask cluster by default, `--scheduler ADDRESS` for an existing
one, `--scheduler sync` in this process); each is `robot3 sim --speed max`'s run of the
scenario (`tools.sweep_run`), judged on the plant's truth. As each finishes its row goes into
DIR/runs.csv (`tools.sweep_table`); at the end, or on Ctrl-C with the rows finished so far,
DIR/summary.csv and DIR/summary.png. `--resume` skips the runs DIR already holds (and runs the
failed ones again); DIR/sweep.json records what the rows depend on besides the grid (scenario,
duration, [set], the config's text, the command line's --set), and a resume that differs in
any of them is refused. SPEC may also name a packaged example (`robot3 sweep valve_spread`,
`tools/sweeps/`). Exit 0 when every run ran, 1 when some failed (their rows say why).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from tools.common import report
from tools.errors import UsageError
from tools.sweep_run import RunResult
from tools.sweep_spec import SweepSpec, plan_runs, read_spec
from tools.sweep_table import PLOT, RUNS, SUMMARY, RunsFile, plot, row_of, run_columns, summary, write_summary

FINGERPRINT = "sweep.json"
NOTE_EVERY_S = 5.0  # the progress line when stderr is not a terminal: a line at most this often


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("spec", metavar="SPEC.toml", help="the sweep's spec, or a packaged example's name "
                        "(valve_spread)")
    parser.add_argument("--out", metavar="DIR", required=True,
                        help="writes DIR/runs.csv, summary.csv, summary.png")
    parser.add_argument("--scheduler", default="local",
                        help="local (default: a Dask cluster over this machine's CPUs), sync (in this "
                        "process), or a Dask scheduler's ADDRESS (tcp://HOST:8786)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="--scheduler local: N worker processes (default: one per CPU)")
    parser.add_argument("--resume", action="store_true",
                        help="go on with DIR: skip the runs it already holds (and run its failed ones again)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from tools.sweep_engine import engine, overhead

    spec = read_spec(args.spec)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: not a directory")
    tasks = plan_runs(spec, args.config, args.overrides, out)  # every config checked here
    out.mkdir(parents=True, exist_ok=True)
    check_fingerprint(out, fingerprint(spec, args.config, args.overrides), args.resume)
    runs = RunsFile(out, run_columns(spec), args.resume)
    todo = [t for t in tasks if t.key not in runs.kept]
    by_key = {t.key: t for t in tasks}
    wall0 = time.perf_counter()
    done: list[tuple[RunResult, float]] = []
    progress = Progress(len(todo), sys.stderr, enabled=not args.json or sys.stderr.isatty())
    interrupted, workers, failed = False, 0, 0
    try:
        eng = engine(args.scheduler, args.workers) if todo else None
        workers = eng.workers if eng is not None else 0
        try:
            for result, arrived in (eng.results(todo) if eng is not None else ()):
                task = by_key[result.key]
                runs.add(row_of(spec, task.values, task.seed, result))
                done.append((result, arrived))
                failed += bool(result.error)
                progress.update(len(done), failed)
        finally:
            if eng is not None:
                eng.close()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        progress.close()
        rows = runs.finish([t.key for t in tasks])
        table = summary(spec, rows)
        write_summary(spec, table, out)
        plot(spec, rows, out / PLOT)
    if interrupted:
        raise KeyboardInterrupt  # the CLI's "interrupted", exit 130: the rows finished are in DIR
    s = {"runs": len(rows), "ran": len(done), "skipped": len(tasks) - len(todo), "failed": sum(
        bool(r["error"]) for r in rows), "wall_s": round(time.perf_counter() - wall0, 3), "workers": workers,
        "scheduler": args.scheduler, "scenario": spec.scenario, "out": str(out),
        "files": [str(out / f) for f in (RUNS, SUMMARY, PLOT)], "overhead": overhead(done), "summary": table}
    report(s, args.json, lambda s: print_summary(spec, s))
    return 1 if s["failed"] else 0


def fingerprint(spec: SweepSpec, config: str | None, overrides: list[str]) -> dict[str, Any]:
    """What a run's figures depend on besides its grid values and seed."""
    from config.loader import packaged_config_text

    text = packaged_config_text() if config is None else Path(config).read_text(encoding="utf-8")
    return {"scenario": spec.scenario, "duration_s": spec.duration_s, "calibrate": spec.calibrate,
            "set": [[k, v] for k, v in spec.fixed], "set_on_command_line": list(overrides),
            "config_sha256": hashlib.sha256(text.encode()).hexdigest(), "log": spec.log}


def check_fingerprint(out: Path, now: dict[str, Any], resume: bool) -> None:
    path = out / FINGERPRINT
    if resume and path.exists():
        before = json.loads(path.read_text(encoding="utf-8"))
        differ = sorted(k for k in {*before, *now} if before.get(k) != now.get(k))
        if differ:
            raise UsageError(f"--resume: {out} was swept with another {', '.join(differ)} ({path}): "
                             "use a new --out DIR")
    if not (out / RUNS).exists() or resume or not _rows_in(out / RUNS):
        path.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n", encoding="utf-8")


def _rows_in(path: Path) -> bool:
    return len(path.read_text(encoding="utf-8").splitlines()) > 1


class Progress:
    """Runs done, failed and the time left, on one line (redrawn on a terminal, else a line
    now and then)."""

    def __init__(self, total: int, stream: TextIO, enabled: bool = True) -> None:
        self.total, self.stream, self.enabled = total, stream, enabled
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._noted = -NOTE_EVERY_S
        self._drawn = False

    def update(self, done: int, failed: int) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        if not self.tty and elapsed - self._noted < NOTE_EVERY_S and done < self.total:
            return
        self._noted = elapsed
        left = elapsed / done * (self.total - done) if done else None
        text = (f"robot3 sweep: {done}/{self.total} runs, {failed} failed, {_clock(elapsed)} elapsed, "
                f"about {_clock(left)} left")
        self.stream.write(f"\r{text}  " if self.tty else text + "\n")
        self.stream.flush()
        self._drawn = self.tty

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    m, s = divmod(round(seconds), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"


def print_summary(spec: SweepSpec, s: dict[str, Any]) -> None:
    lines = [f"robot3 sweep: {spec.scenario}, {spec.duration_s:g} s: {s['runs']} runs ({s['ran']} ran, "
             f"{s['skipped']} already in {s['out']}), {s['failed']} failed, {s['wall_s']:.1f} s on "
             f"{s['workers']} worker(s) ({s['scheduler']})"]
    fig = spec.plot_figure
    head = [*spec.swept, "runs", "falls", "success", f"{fig} median", "worst"]
    rows = [[*(str(r[k]) for k in spec.swept), str(r["runs"]), str(r["falls"]),
             "-" if r["success_rate"] is None else f"{100 * r['success_rate']:.0f} %",
             _num(r[f"{fig}_median"]), _num(r[f"{fig}_worst"])] for r in s["summary"]]
    widths = [max(len(c) for c in col) for col in zip(head, *rows, strict=True)]
    for cells in (head, *rows):
        lines.append("  " + "  ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True)))
    lines.append("  files: " + ", ".join(s["files"]))
    print("\n".join(lines))


def _num(v: Any) -> str:
    return "-" if v is None else f"{v:.4g}"
