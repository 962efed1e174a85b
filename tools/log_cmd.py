"""`robot3 log SUBCOMMAND PATH`: inspect, check, export, plot and merge MCAP logs.

PATH is one .mcap file or a run directory (llc.mcap, hlc.mcap, sim.mcap and rotated parts).

- `info`: per file and topic, counts, rates and times; metadata and attachment names; dropped
  records; faults (events at WARNING or above); whether each file is complete.
- `check`: every message against its schema, the tick sequence of `/llc/ticks`, log-time order
  and sequence numbers per topic, truncation. Exit 0 when valid and complete, 1 otherwise.
- `export --out DIR`: one CSV per topic (`mcaplog.export`).
- `plot --out FILE.png`: joints, valve raster, any topic's fields (`mcaplog.plot`).
- `merge RUN_DIR --out FILE.mcap`: one time-ordered file on the LLC's clock (`mcaplog.merge`).

The work is in `mcaplog`; this module only parses and prints (and imports `mcaplog` lazily:
the parser of every command is built at each start of `robot3`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from tools.common import config_from, report
from tools.errors import UsageError

SUBCOMMANDS = ("info", "check", "export", "plot", "merge")


def add_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    sub = parser.add_subparsers(dest="log_command", metavar="SUBCOMMAND", required=True)

    def command(name: str, help_text: str, path_help: str = "an .mcap file or a run directory") -> Any:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("path", metavar="PATH", help=path_help)
        # accepted after the subcommand too; SUPPRESS keeps values given before it
        p.add_argument("--config", metavar="PATH", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        p.add_argument("--set", metavar="KEY=VALUE", action="append", default=argparse.SUPPRESS,
                       dest="overrides", help=argparse.SUPPRESS)
        p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                       help=argparse.SUPPRESS)
        p.add_argument("--json", action="store_true", help="print one JSON object")
        return p

    command("info", "counts, rates, times, metadata, drops and faults per file and topic")
    command("check", "validate schemas, tick sequence, time order, sequence numbers, completeness")
    p = command("export", "one CSV per topic")
    p.add_argument("--out", metavar="DIR", required=True, help="directory for the CSV files")
    p.add_argument("--topics", metavar="T1,T2", default=None, help="only these topics (default: all)")
    _window(p)
    p = command("plot", "PNG plots of joints, valves or any topic's fields")
    p.add_argument("--out", metavar="FILE.png", required=True)
    p.add_argument("--topic", default=None, help="a topic whose --fields to plot")
    p.add_argument("--fields", metavar="a,b", default=None, help="numeric fields; name[3] for an element")
    p.add_argument("--joints", metavar="L1.ctf,R2.ft|all", default=None, help="joint angles, one panel each")
    p.add_argument("--valves", metavar="0-5,12", default=None, help="valve masks as a raster")
    _window(p)
    p = command("merge", "all files of a run -> one time-ordered MCAP on the LLC's clock",
                path_help="a run directory")
    p.add_argument("--out", metavar="FILE.mcap", required=True)
    p.add_argument("--offset-ns", type=int, default=None,
                   help="HLC clock minus LLC clock (default: 0 in simulation, else estimated from the link)")


def _window(p: argparse.ArgumentParser) -> None:
    p.add_argument("--start", type=float, default=None, metavar="S",
                   help="from S s after the run's first message")
    p.add_argument("--end", type=float, default=None, metavar="S",
                   help="until S s after the run's first message")


def _list(text: str | None) -> list[str]:
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def run(args: argparse.Namespace) -> int:
    from mcaplog.errors import LogFileError
    from mcaplog.runs import RequestError

    start, end = getattr(args, "start", None), getattr(args, "end", None)
    if start is not None and end is not None and end <= start:
        raise UsageError("--end must be after --start")
    try:
        return HANDLERS[args.log_command](args)
    except (LogFileError, RequestError) as exc:
        raise UsageError(str(exc)) from None


def _info(args: argparse.Namespace) -> int:
    from mcaplog.inspect import info

    result = info(args.path)
    report(result, args.json, _print_info)
    return 0


def _rel(ns: int | None, t0: int | None) -> str:
    return "-" if ns is None or t0 is None else f"{(ns - t0) / 1e9:.3f}"


def _utc(ns: int | None) -> str:
    import datetime

    if ns is None:
        return "-"
    moment = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.UTC)
    return moment.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _num(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def _print_info(r: dict[str, Any]) -> None:
    t0 = r["first_ns"]
    print(f"{r['path']}: {r['messages']} messages over {_num(r['duration_s'], '.3f')} s from {_utc(t0)}, "
          f"{'complete' if r['complete'] else 'INCOMPLETE'} (times below: s from the start)")
    for f in r["files"]:
        state = "complete" if f["complete"] else f"INCOMPLETE ({f['error']})"
        print(f"\n{f['file']}: {f['bytes']} bytes, {f['messages']} messages, {state}")
        print(f"  {'topic':<18} {'count':>8} {'rate Hz':>9} {'first s':>9} {'last s':>9} {'dur s':>8}")
        for name, t in f["topics"].items():
            print(f"  {name:<18} {t['count']:>8} {_num(t['rate_hz'], '.2f'):>9} {_rel(t['first_ns'], t0):>9} "
                  f"{_rel(t['last_ns'], t0):>9} {_num(t['duration_s'], '.3f'):>8}")
    print(f"\nmetadata: {', '.join(r['metadata']) or '-'}")
    print(f"attachments: {', '.join(r['attachments']) or '-'}")
    drops = "; ".join(f"{p}: " + ", ".join(f"{k}={v}" for k, v in d.items()) for p, d in r["dropped"].items())
    print(f"dropped: {drops or '-'}")
    print(f"faults (WARNING and above): {r['faults']['count']}")
    for fault in r["faults"]["first"]:
        when = _rel(fault["log_time_ns"], t0)
        print(f"  {when} s {fault['topic']} level {fault['level']}: {fault['message']}")


def _check(args: argparse.Namespace) -> int:
    from mcaplog.inspect import check

    result = check(args.path)
    report(result, args.json, _print_check)
    return 0 if result["ok"] else 1


def _print_check(r: dict[str, Any]) -> None:
    t = r["ticks"]
    span = f"ticks {t['first_tick']}..{t['end_tick'] - 1}, " if t["frames"] else ""
    print(f"{r['path']}: {r['messages']} messages in {len(r['files'])} file(s); /llc/ticks: {t['frames']} "
          f"frames, {span}{t['gaps']} gap(s), {t['overlaps']} overlap(s)")
    for kind, n in r["problem_counts"].items():
        print(f"{kind}: {n}")
    for p in r["problems"]:
        where = " ".join(str(p[k]) for k in ("file", "topic") if k in p)
        print(f"  [{p['kind']}] {where}: {p['detail']}")
    print("OK" if r["ok"] else "PROBLEMS FOUND")


def _export(args: argparse.Namespace) -> int:
    from mcaplog.export import export

    topics = _list(args.topics) or None
    result = export(args.path, args.out, topics=topics, start_s=args.start, end_s=args.end)
    report(result, args.json, _print_export)
    return 0


def _print_export(r: dict[str, Any]) -> None:
    for f in r["files"]:
        print(f"{f['file']}: {f['rows']} rows ({f['topic']})")
    for topic, n in r["skipped"].items():
        print(f"skipped {n} message(s) of {topic} (not in the catalog or not decodable)", file=sys.stderr)


def _plot(args: argparse.Namespace) -> int:
    from mcaplog.plot import PlotRequest, parse_valves, plot

    if args.fields and not args.topic:
        raise UsageError("--fields needs --topic")
    req = PlotRequest(joints=_list(args.joints), valves=parse_valves(args.valves) if args.valves else [],
                      topic=args.topic, fields=_list(args.fields), start_s=args.start, end_s=args.end,
                      config=lambda: config_from(args))
    result = plot(args.path, args.out, req)
    report(result, args.json, lambda r: print(f"wrote {r['out']} ({', '.join(r['panels'])})"))
    return 0


def _merge(args: argparse.Namespace) -> int:
    from mcaplog.merge import merge

    result = merge(args.path, args.out, offset_ns=args.offset_ns)
    report(result, args.json, _print_merge)
    return 0


def _print_merge(r: dict[str, Any]) -> None:
    c = r["clock"]
    print(f"wrote {r['out']}: {r['messages']} messages from {len(r['files'])} file(s), "
          f"{len(r['topics'])} topics")
    print(f"HLC clock offset: {c['offset_ns']} ns ({c['source']})")
    if c.get("matched_frames"):
        lo, hi = c["offset_bounds_ns"]
        down, up = c["delay_llc_to_hlc_ns"], c["delay_hlc_to_llc_ns"]
        print(f"  from {c['matched_frames']} matched link frames; offset within [{lo}, {hi}] ns; "
              f"one-way delay LLC->HLC {down['min']}..{down['max']} ns, HLC->LLC {up['min']}..{up['max']} ns")


HANDLERS: dict[str, Callable[[argparse.Namespace], int]] = {
    "info": _info, "check": _check, "export": _export, "plot": _plot, "merge": _merge,
}
