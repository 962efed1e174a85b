"""`robot3 log info` and `robot3 log check`: what a run holds, and whether it is whole and valid.

Both stream every file from its start (`mcaplog.reader`), so a truncated file reports its readable
part instead of failing. Files are taken per process in writing order (`llc.mcap`, then
`llc-001.mcap`, ...) because sequence numbers and the tick count continue across a rotation.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcaplog.errors import LogFileError, SchemaError
from mcaplog.reader import Scan, iter_file
from mcaplog.runs import NS, files_by_process
from mcaplog.skips import recorded_skips
from mcaplog.topics import BY_NAME, LOG_LEVELS, decode

WARNING = LOG_LEVELS["warning"]
FIRST_FAULTS = 5
MAX_PER_KIND = 10  # problems listed per kind; all are counted


@dataclass
class _Span:
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    def add(self, t: int) -> None:
        self.count += 1
        self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
        self.last_ns = t if self.last_ns is None else max(self.last_ns, t)

    def report(self) -> dict[str, Any]:
        duration = None
        rate = None
        if self.first_ns is not None and self.last_ns is not None:
            duration = (self.last_ns - self.first_ns) / NS
            # count-1 intervals: a 100 Hz topic over exactly 1 s has 101 messages
            rate = (self.count - 1) / duration if duration > 0 else None
        return {"count": self.count, "first_ns": self.first_ns, "last_ns": self.last_ns,
                "duration_s": duration, "rate_hz": rate}


def _json_body(data: bytes) -> dict[str, Any] | None:
    try:
        value = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    return value if isinstance(value, dict) else None


def info(path: str | Path) -> dict[str, Any]:
    files: list[dict[str, Any]] = []
    run_topics: dict[str, _Span] = {}
    run_span = _Span()
    metadata: dict[str, None] = {}
    attachments: list[str] = []
    stats: dict[str, tuple[int, dict[str, Any]]] = {}  # process -> newest log_stats
    status: tuple[int, dict[str, Any]] | None = None  # newest /llc/status
    faults: list[tuple[int, str, int, str]] = []
    for paths in files_by_process(path).values():
        for f in paths:
            scan = Scan(f)
            topics: dict[str, _Span] = {}
            for m in iter_file(f, scan):
                topics.setdefault(m.topic, _Span()).add(m.log_time_ns)
                run_topics.setdefault(m.topic, _Span()).add(m.log_time_ns)
                run_span.add(m.log_time_ns)
                if m.topic.endswith("/log_stats") or m.topic == "/llc/status" or m.topic.endswith("/events"):
                    body = _json_body(m.data)
                    if body is None:
                        continue
                    t = m.log_time_ns
                    if m.topic.endswith("/log_stats"):
                        process = m.topic.split("/")[1]
                        if process not in stats or t >= stats[process][0]:
                            stats[process] = (t, body)
                    elif m.topic == "/llc/status":
                        if status is None or t >= status[0]:
                            status = (t, body)
                    elif isinstance(body.get("level"), int) and body["level"] >= WARNING:
                        faults.append((t, m.topic, body["level"], str(body.get("message", ""))))
            for name in scan.metadata:
                metadata[name] = None
            attachments.extend(a.name for a in scan.attachments if a.name not in attachments)
            span = _Span()
            for s in topics.values():
                span.count += s.count
                for edge in (s.first_ns, s.last_ns):
                    if edge is not None:
                        span.first_ns = edge if span.first_ns is None else min(span.first_ns, edge)
                        span.last_ns = edge if span.last_ns is None else max(span.last_ns, edge)
            files.append({"file": str(f), "bytes": scan.file_bytes, "complete": scan.complete,
                          "error": scan.error, "messages": scan.messages,
                          **{k: v for k, v in span.report().items() if k != "count"},
                          "topics": {k: v.report() for k, v in sorted(topics.items())}})
    dropped: dict[str, dict[str, int]] = {}
    for process, (_, body) in sorted(stats.items()):
        if isinstance(body.get("dropped"), int):
            dropped.setdefault(process, {})["log_stats"] = body["dropped"]
    if status is not None:
        for key in ("frames_dropped", "log_dropped"):
            if isinstance(status[1].get(key), int):
                dropped.setdefault("llc", {})[key] = status[1][key]
    faults.sort()
    return {
        "path": str(path),
        "files": files,
        "complete": all(f["complete"] for f in files),
        "messages": run_span.count,
        **{k: v for k, v in run_span.report().items() if k != "count"},
        "topics": {k: v.report() for k, v in sorted(run_topics.items())},
        "metadata": sorted(metadata),
        "attachments": attachments,
        "dropped": dropped,
        "dropped_total": sum(sum(d.values()) for d in dropped.values()),
        "faults": {"count": len(faults),
                   "first": [{"log_time_ns": t, "topic": topic, "level": level, "message": text}
                             for t, topic, level, text in faults[:FIRST_FAULTS]]},
    }


def readable_bytes(path: Path) -> int:
    """Bytes up to the end of the last whole record: what a reader can use of a cut file.
    Chunks are skipped, not decompressed, so this costs one read of the file."""
    from mcap.stream_reader import StreamReader

    end = 0
    with path.open("rb") as stream:
        reader = StreamReader(stream, emit_chunks=True)
        try:
            for _ in reader.records:
                end = stream.tell()
        except Exception:  # the damage itself is what we are measuring; scan reports its text
            pass
    return end


class _Problems:
    def __init__(self) -> None:
        self.listed: list[dict[str, Any]] = []
        self.counts: Counter[str] = Counter()

    def add(self, kind: str, detail: str, **where: Any) -> None:
        self.counts[kind] += 1
        if self.counts[kind] <= MAX_PER_KIND:
            self.listed.append({"kind": kind, "detail": detail, **where})


@dataclass
class _TickState:
    frames: int = 0
    first_tick: int | None = None
    next_tick: int | None = None
    gaps: int = 0
    overlaps: int = 0


def _check_frame(frame: dict[str, Any], state: _TickState, problems: _Problems,
                 where: dict[str, Any]) -> None:
    first = int(frame["first_tick"])
    n = len(frame["valve_mask"])
    state.frames += 1
    if state.first_tick is None:
        state.first_tick = first
    expected = state.next_tick
    if expected is not None and first > expected:
        state.gaps += 1
        problems.add("tick_gap", f"ticks {expected}..{first - 1} missing ({first - expected} ticks)",
                     expected_tick=expected, first_tick=first, missing=first - expected, **where)
    elif expected is not None and first < expected:
        state.overlaps += 1
        problems.add("tick_overlap", f"ticks {first}..{expected - 1} logged twice ({expected - first} ticks)",
                     expected_tick=expected, first_tick=first, repeated=expected - first, **where)
    state.next_tick = first + n
    lengths = {len(frame["adc_channel"]), len(frame["adc_raw"]), len(frame["adc_tick"])}
    if len(lengths) != 1:
        problems.add("adc_lengths", f"frame at tick {first}: adc_channel, adc_raw, adc_tick have lengths "
                     f"{len(frame['adc_channel'])}, {len(frame['adc_raw'])}, {len(frame['adc_tick'])}",
                     first_tick=first, **where)
    outside = [off for off in frame["adc_tick"] if off >= n]
    if outside:
        problems.add("adc_tick", f"frame at tick {first} has {n} ticks but samples at offsets "
                     f"{outside[:5]}", first_tick=first, offsets=outside[:5], **where)


def check(path: str | Path) -> dict[str, Any]:
    problems = _Problems()
    files: list[dict[str, Any]] = []
    ticks = _TickState()
    stalls: dict[int, int] = {}  # the LLC's skipped ticks ({first tick: ticks}, its events)
    total = 0
    for paths in files_by_process(path).values():
        last_time: dict[str, int] = {}
        last_seq: dict[str, int] = {}
        for f in paths:
            scan = Scan(f)
            try:
                for m in iter_file(f, scan, validate_crcs=True):
                    total += 1
                    where = {"file": f.name, "topic": m.topic, "log_time_ns": m.log_time_ns}
                    prev_t = last_time.get(m.topic)
                    if prev_t is not None and m.log_time_ns < prev_t:
                        problems.add("time_order", f"log time {m.log_time_ns} after {prev_t} "
                                     f"({(prev_t - m.log_time_ns) / 1e6:.3f} ms backwards)", **where)
                    last_time[m.topic] = max(m.log_time_ns, prev_t if prev_t is not None else m.log_time_ns)
                    prev_seq = last_seq.get(m.topic)
                    if prev_seq is not None and m.sequence != prev_seq + 1:
                        problems.add("sequence", f"sequence {m.sequence} after {prev_seq}",
                                     expected=prev_seq + 1, sequence=m.sequence, **where)
                    last_seq[m.topic] = m.sequence
                    topic = BY_NAME.get(m.topic)
                    if topic is None:
                        problems.add("unknown_topic", f"topic {m.topic!r} is not in the catalog", **where)
                        continue
                    try:
                        decoded = decode(topic, m.data)
                    except SchemaError as exc:
                        problems.add("schema", str(exc), **where)
                        continue
                    if m.topic == "/llc/ticks":
                        _check_frame(decoded, ticks, problems, where)
                    elif m.topic == "/llc/events":
                        stalls.update(recorded_skips([str(decoded.get("message", ""))]))
            except LogFileError as exc:  # damage the streaming reader cannot step over
                scan.error = scan.error or str(exc)
                problems.add("unreadable", str(exc), file=f.name)
            entry: dict[str, Any] = {"file": str(f), "bytes": scan.file_bytes, "complete": scan.complete,
                                     "messages": scan.messages, "last_ns": scan.last_ns, "error": scan.error}
            if not scan.complete:
                readable = readable_bytes(f)
                entry["readable_bytes"] = readable
                entry["lost_bytes"] = scan.file_bytes - readable
                last = "none" if scan.last_ns is None else str(scan.last_ns)
                problems.add("incomplete", f"{scan.messages} messages readable up to log time {last}, "
                             f"{scan.file_bytes - readable} bytes after the readable part lost: {scan.error}",
                             file=f.name, messages=scan.messages, last_ns=scan.last_ns,
                             lost_bytes=scan.file_bytes - readable, error=scan.error)
            files.append(entry)
    tick_report: dict[str, Any] = {"frames": ticks.frames, "first_tick": ticks.first_tick,
                                   "end_tick": ticks.next_tick, "gaps": ticks.gaps,
                                   "overlaps": ticks.overlaps,
                                   # logged, held mask and no sample: contiguous, and accounted
                                   "stalls": len(stalls), "skipped": sum(stalls.values())}
    return {
        "path": str(path),
        "ok": not problems.counts,
        "complete": all(f["complete"] for f in files),
        "messages": total,
        "files": files,
        "ticks": tick_report,
        "problem_counts": dict(sorted(problems.counts.items())),
        "problems": problems.listed,
    }
