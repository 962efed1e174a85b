"""Read robot3 MCAP logs record by record, whole or truncated.

Every reader here streams the file from the start (`mcap.stream_reader.StreamReader`) instead
of seeking through the summary, so a file cut short by a crash reads up to its last complete
chunk: `scan()` says where the readable part ends and why. A run directory is read as the
time-ordered union of its files.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from mcaplog.errors import LogFileError


@dataclass(frozen=True)
class LoggedMessage:
    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    file: Path


@dataclass
class Scan:
    """What a streaming pass over one file found."""

    path: Path
    file_bytes: int = 0
    complete: bool = False  # reached the footer
    error: str = ""  # why it stopped early ("" when complete)
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[Attachment] = field(default_factory=list)


def log_files(path: str | Path) -> list[Path]:
    """The MCAP files of a run directory (sorted by name), or the one file given."""
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise LogFileError(f"{p}: no .mcap files in this directory")
        return files
    if not p.exists():
        raise LogFileError(f"{p}: no such file or directory")
    return [p]


def _stream(path: Path, scan: Scan, validate_crcs: bool) -> Iterator[LoggedMessage]:
    try:
        stream = path.open("rb")
    except OSError as exc:
        raise LogFileError(f"{path}: {exc.strerror}") from None
    with stream:
        scan.file_bytes = path.stat().st_size
        reader = StreamReader(stream, validate_crcs=validate_crcs)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    channel = scan.channels.get(record.channel_id)
                    if channel is None:
                        raise LogFileError(f"{path}: message on unknown channel {record.channel_id}")
                    schema = scan.schemas.get(channel.schema_id)
                    scan.messages += 1
                    t = record.log_time
                    scan.first_ns = t if scan.first_ns is None else min(scan.first_ns, t)
                    scan.last_ns = t if scan.last_ns is None else max(scan.last_ns, t)
                    yield LoggedMessage(channel.topic, schema.name if schema else "", t,
                                        record.publish_time, record.sequence, bytes(record.data), path)
                elif isinstance(record, Channel):
                    scan.channels[record.id] = record
                elif isinstance(record, Schema):
                    scan.schemas[record.id] = record
                elif isinstance(record, Metadata):
                    scan.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    scan.attachments.append(record)
                elif isinstance(record, Footer):
                    scan.complete = True
        except EndOfFile:
            scan.error = ("the file ends without its footer, cut inside a record: the writer did not "
                          "finish it (a crash or a kill?)")
        except (McapError, EOFError, ValueError, OSError) as exc:  # a damaged tail
            scan.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        except Exception as exc:  # the mcap reader raises plain errors on some damage, too
            if isinstance(exc, LogFileError):
                raise
            scan.error = f"{type(exc).__name__}: {exc}"
        if not scan.complete and not scan.error:
            scan.error = "no footer: the file was not finished (the writer stopped before closing it)"


def scan_file(path: str | Path, validate_crcs: bool = True) -> tuple[Scan, list[LoggedMessage]]:
    """Read a whole file: its scan and every readable message (in file order)."""
    scan = Scan(Path(path))
    messages = list(_stream(Path(path), scan, validate_crcs))
    return scan, messages


def iter_file(path: str | Path, scan: Scan | None = None,
              validate_crcs: bool = False) -> Iterator[LoggedMessage]:
    """The readable messages of one file, in file order; `scan` (if given) is filled in as it goes."""
    return _stream(Path(path), scan if scan is not None else Scan(Path(path)), validate_crcs)


def iter_run(path: str | Path, topics: Iterable[str] | None = None, start_ns: int | None = None,
             end_ns: int | None = None) -> Iterator[LoggedMessage]:
    """Messages of a file or run directory in log-time order (files merged), filtered by topic
    and by the window start_ns <= t < end_ns. Each file must be in log-time order per topic,
    which the writer guarantees; across topics small disorder is sorted within the file."""
    wanted = set(topics) if topics is not None else None
    iterators = []
    for f in log_files(path):
        msgs = [m for m in iter_file(f) if (wanted is None or m.topic in wanted)
                and (start_ns is None or m.log_time_ns >= start_ns)
                and (end_ns is None or m.log_time_ns < end_ns)]
        msgs.sort(key=lambda m: m.log_time_ns)
        iterators.append(iter(msgs))
    yield from heapq.merge(*iterators, key=lambda m: m.log_time_ns)


def read_metadata(path: str | Path | Iterable[Path]) -> dict[str, dict[str, str]]:
    """The metadata records of a file, a run directory or the given files: of each name the
    first file's record (within a file, its last)."""
    files = log_files(path) if isinstance(path, (str, Path)) else list(path)
    out: dict[str, dict[str, str]] = {}
    for f in files:
        scan = Scan(f)
        for _ in _stream(f, scan, False):
            pass
        for name, values in scan.metadata.items():
            out.setdefault(name, values)
    return out


def read_attachment(files: Iterable[Path], name: str) -> bytes | None:
    """The data of the first attachment called `name` in the given files, or None."""
    for f in files:
        scan = Scan(f)
        for _ in _stream(f, scan, False):
            pass
        for attachment in scan.attachments:
            if attachment.name == name:
                return bytes(attachment.data)
    return None
