"""`robot3 log merge`: a run directory's files -> one time-ordered MCAP file on one clock.

Schemas, channels, metadata and attachments come from the sources; metadata or an attachment
whose name two processes use with different contents is kept once per process as
`<process>/<name>`. The HLC's log times are moved onto the LLC's clock: by 0 when the run was
simulated (every process read the same clock), else by the offset `mcaplog.clock` estimates
from the link frames both ends logged, unless the caller gives one.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcaplog.clock import Frame, OffsetEstimate, estimate_offset
from mcaplog.errors import LogFileError, SchemaError
from mcaplog.reader import LoggedMessage, Scan, iter_file
from mcaplog.runs import files_by_process, metadata_of
from mcaplog.topics import BY_NAME, decode

SHIFTED = "hlc"  # the process whose clock is moved onto the LLC's


def link_frames(paths: list[Path], topic: str) -> Iterator[Frame]:
    link = BY_NAME[topic]
    for f in paths:
        for m in iter_file(f):
            if m.topic != topic:
                continue
            try:
                d = decode(link, m.data)
            except SchemaError:
                continue
            yield m.log_time_ns, int(d["direction"]), bytes(d["raw"])


def clock_offset(groups: dict[str, list[Path]], override_ns: int | None) -> dict[str, Any]:
    """How much to subtract from the HLC's log times, and where that figure came from."""
    if override_ns is not None:
        return {"offset_ns": override_ns, "source": "override"}
    first = groups.get("llc") or groups.get(SHIFTED)
    source = metadata_of(first[0]).get("robot3.clock", {}).get("source") if first else None
    if source == "simulated" or (source is None and "sim" in groups):
        return {"offset_ns": 0, "source": "simulation (one clock)"}
    if SHIFTED not in groups:
        return {"offset_ns": 0, "source": "no hlc file"}
    if "llc" not in groups:
        return {"offset_ns": 0, "source": "no llc file"}
    # no wire-time correction (estimate_offset's `baud`): through the pty relay it made the
    # estimate worse (+1.3 ms against -0.9 ms, truth 0, one machine) and inverted the bounds
    est: OffsetEstimate | None = estimate_offset(link_frames(groups["llc"], "/llc/link"),
                                                 link_frames(groups["hlc"], "/hlc/link"))
    if est is None:
        return {"offset_ns": 0, "source": "none (no link frame found at both ends)", "matched_frames": 0}
    return {"offset_ns": est.offset_ns, "source": "link frames", "matched_frames": est.matched,
            "matched_llc_to_hlc": est.matched_down, "matched_hlc_to_llc": est.matched_up,
            "offset_bounds_ns": list(est.offset_bounds_ns),
            "delay_llc_to_hlc_ns": {"min": est.delay_down_ns[0], "max": est.delay_down_ns[1]},
            "delay_hlc_to_llc_ns": {"min": est.delay_up_ns[0], "max": est.delay_up_ns[1]}}


@dataclass
class _Named:
    """Records by name, per process, so clashes can be told from repeats."""

    by_name: dict[str, list[tuple[str, Any]]] = field(default_factory=dict)

    def add(self, process: str, name: str, value: Any) -> None:
        entries = self.by_name.setdefault(name, [])
        if all(v != value for _, v in entries):
            entries.append((process, value))

    def resolved(self) -> list[tuple[str, str, Any]]:
        """(name to write, source name, value)."""
        out = []
        for name, entries in self.by_name.items():
            if len(entries) == 1:
                out.append((name, name, entries[0][1]))
            else:
                seen: dict[str, int] = {}
                for process, value in entries:
                    seen[process] = seen.get(process, 0) + 1
                    suffix = "" if seen[process] == 1 else f"#{seen[process]}"
                    out.append((f"{process}/{name}{suffix}", name, value))
        return out


def merge(run_dir: str | Path, out: str | Path, offset_ns: int | None = None) -> dict[str, Any]:
    from mcap.writer import CompressionType, Writer

    groups = files_by_process(run_dir)
    out_path = Path(out)
    sources = [f for paths in groups.values() for f in paths]
    if any(out_path.resolve() == f.resolve() for f in sources):
        raise LogFileError(f"{out_path}: the output would overwrite one of the run's files")
    clock = clock_offset(groups, offset_ns)
    shift = int(clock["offset_ns"])

    metadata, attachments = _Named(), _Named()
    att_times: dict[tuple[str, str, bytes], tuple[int, int]] = {}
    schemas: dict[tuple[str, str, bytes], int] = {}
    channels: dict[tuple[str, str, tuple[str, str, bytes]], int] = {}
    plan: list[tuple[int, int, int, LoggedMessage, int]] = []  # (time, file order, n, msg, channel)
    files_report = []
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with out_path.open("wb") as stream:
        writer: Any = Writer(stream, compression=CompressionType.ZSTD)  # mcap is untyped
        writer.start(profile="robot3", library="robot3 log merge")
        order = 0
        for process, paths in groups.items():
            delta = -shift if process == SHIFTED else 0
            for f in paths:
                scan = Scan(f)
                msgs = list(iter_file(f, scan))
                topic_channel: dict[str, int] = {}
                for ch in scan.channels.values():
                    sch = scan.schemas.get(ch.schema_id)
                    skey = (sch.name, sch.encoding, bytes(sch.data)) if sch else ("", "", b"")
                    if skey not in schemas:
                        schemas[skey] = writer.register_schema(*skey) if sch else 0
                    ckey = (ch.topic, ch.message_encoding, skey)
                    if ckey not in channels:
                        channels[ckey] = writer.register_channel(ch.topic, ch.message_encoding,
                                                                 schemas[skey], dict(ch.metadata))
                    topic_channel[ch.topic] = channels[ckey]
                for name, values in scan.metadata.items():
                    metadata.add(process, name, values)
                for a in scan.attachments:
                    # each rotated file stamps its own copy with its opening time: compare contents
                    attachments.add(process, a.name, (a.media_type, bytes(a.data)))
                    att_times.setdefault((a.name, a.media_type, bytes(a.data)), (a.create_time, a.log_time))
                for m in msgs:
                    t = m.log_time_ns + delta
                    if t < 0:
                        raise LogFileError(f"{f}: offset {shift} ns moves a message before 1970")
                    plan.append((t, order, len(plan), m, topic_channel[m.topic]))
                order += 1
                files_report.append({"file": str(f), "process": process, "messages": len(msgs),
                                     "complete": scan.complete, "shift_ns": delta})
        # the sources' order of equal times is kept: by file, then as they were in the file
        plan.sort(key=lambda p: (p[0], p[1], p[2]))
        for t, _, _, m, channel in plan:
            publish = m.publish_time_ns + (t - m.log_time_ns)
            writer.add_message(channel, t, m.data, max(publish, 0), m.sequence)
        meta_names = []
        for name, _, values in metadata.resolved():
            writer.add_metadata(name, values)
            meta_names.append(name)
        writer.add_metadata("robot3.merge", {
            "sources": json.dumps([r["file"] for r in files_report]),
            "hlc_offset_ns": str(shift), "offset_source": str(clock["source"])})
        att_names = []
        for name, base, (media_type, data) in attachments.resolved():
            create_time, log_time = att_times.get((base, media_type, data), (0, 0))
            writer.add_attachment(create_time, log_time, name, media_type, data)
            att_names.append(name)
        writer.finish()
    return {"out": str(out_path), "messages": len(plan), "files": files_report,
            "topics": sorted({c[0] for c in channels}), "metadata": [*meta_names, "robot3.merge"],
            "attachments": att_names, "clock": clock,
            "first_ns": plan[0][0] if plan else None, "last_ns": plan[-1][0] if plan else None}
