"""Write one process's topics to MCAP files in a run directory: chunked, zstd, flushed, rotated.

`RunLogWriter(directory, process)` writes `<process>.mcap` (rotated files continue as
`<process>-001.mcap`, `-002`, ...), registering the catalog's schemas and channels for that
process up front (so every file names every topic it can hold, even one never written). The
run's metadata (config, version, command line, clock) goes into every file as MCAP Metadata
records, attachments (the MJCF, calibration tables) as Attachments.

Crash safety: the chunk in progress is finished and the file flushed to the OS whenever
`flush_interval_ns` of log time has passed since the last flush (250 ms by default), so a
`kill -9` loses at most that much; `close()` (end of run, SIGINT, SIGTERM) writes the summary
and footer. A file that lost its summary is still readable record by record (`mcaplog.reader`).

Not real-time: this runs in the writer process (`mcaplog.writer_proc`) or, in lockstep
simulations and tests, inline. Producers hand records to it through `mcaplog.handoff`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from mcaplog.errors import LogError
from mcaplog.topics import Process, Topic, topics_of

FLUSH_INTERVAL_NS = 250_000_000
CHUNK_BYTES = 512 * 1024  # a chunk closes at this size or at the flush interval, whichever first
PROFILE = "robot3"


@dataclass(frozen=True)
class Attachment:
    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True)
class WriterOptions:
    flush_interval_ns: int = FLUSH_INTERVAL_NS
    chunk_bytes: int = CHUNK_BYTES
    rotate_bytes: int = 0  # start a new file past this size; 0 = never
    rotate_ns: int = 0  # start a new file after this much log time; 0 = never
    compression: str = "zstd"  # zstd | lz4 | none

    def __post_init__(self) -> None:
        if self.flush_interval_ns <= 0:
            raise LogError(f"flush interval must be > 0 ns, got {self.flush_interval_ns}")
        if self.compression not in _COMPRESSION:
            raise LogError(f"compression must be one of {sorted(_COMPRESSION)}, got {self.compression!r}")


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def file_name(process: str, index: int) -> str:
    return f"{process}.mcap" if index == 0 else f"{process}-{index:03d}.mcap"


class RunLogWriter:
    def __init__(self, directory: str | Path, process: Process, *,
                 metadata: Mapping[str, Mapping[str, str]] | None = None,
                 attachments: Sequence[Attachment] = (), options: WriterOptions | None = None) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.process = process
        self.options = options or WriterOptions()
        self.metadata = {k: dict(v) for k, v in (metadata or {}).items()}
        self.attachments = list(attachments)
        self.topics: tuple[Topic, ...] = topics_of(process)
        self.records = 0  # in all files
        self.files: list[Path] = []
        self._index = 0
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._file_start_ns: int | None = None
        self._flushed_ns: int | None = None
        self._open()

    # ---- files ------------------------------------------------------------------------------
    def _open(self) -> None:
        path = self.directory / file_name(self.process, self._index)
        stream = path.open("wb")
        writer = Writer(stream, chunk_size=self.options.chunk_bytes,
                        compression=_COMPRESSION[self.options.compression])
        writer.start(profile=PROFILE, library=f"robot3 mcaplog ({self.process})")
        self._channels = {}
        for topic in self.topics:
            schema_id = writer.register_schema(topic.schema_name, topic.schema_encoding, topic.schema_data())
            self._channels[topic.name] = writer.register_channel(topic.name, topic.message_encoding,
                                                                 schema_id)
        for name, values in self.metadata.items():
            writer.add_metadata(name, values)
        now = time.time_ns()
        for att in self.attachments:
            writer.add_attachment(now, now, att.name, att.media_type, att.data)
        self._stream, self._writer = stream, writer
        self._file_start_ns = self._flushed_ns = None
        self.files.append(path)

    def _finish(self) -> None:
        if self._writer is not None and self._stream is not None:
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._stream.close()
        self._writer = self._stream = None

    def _rotate_if_due(self, log_time_ns: int) -> None:
        opts = self.options
        assert self._stream is not None
        by_size = opts.rotate_bytes and self._stream.tell() >= opts.rotate_bytes
        by_time = (opts.rotate_ns and self._file_start_ns is not None
                   and log_time_ns - self._file_start_ns >= opts.rotate_ns)
        if by_size or by_time:
            self._finish()
            self._index += 1
            self._open()

    # ---- records ----------------------------------------------------------------------------
    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """Metadata for this file and every later one (e.g. the LLC's clock, known once it runs)."""
        self.metadata[name] = dict(values)
        assert self._writer is not None
        self._writer.add_metadata(name, dict(values))

    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None) -> None:
        if self._writer is None:
            raise LogError(f"{self.process} log is closed")
        channel = self._channels.get(topic)
        if channel is None:
            raise LogError(f"{self.process} log has no topic {topic!r}")
        if self._file_start_ns is None:
            self._file_start_ns = self._flushed_ns = log_time_ns
        else:
            self._rotate_if_due(log_time_ns)
            if self._file_start_ns is None:  # a new file
                self._file_start_ns = self._flushed_ns = log_time_ns
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        self._writer.add_message(channel, log_time_ns, data,
                                 log_time_ns if publish_time_ns is None else publish_time_ns, seq)
        self.records += 1
        assert self._flushed_ns is not None
        if log_time_ns - self._flushed_ns >= self.options.flush_interval_ns:
            self.flush()
            self._flushed_ns = log_time_ns

    def flush(self) -> None:
        """Finish the chunk in progress and hand the bytes to the OS (what a crash keeps)."""
        if self._writer is not None:
            self._writer.flush()  # type: ignore[no-untyped-call]

    @property
    def bytes_written(self) -> int:
        done = sum(p.stat().st_size for p in self.files[:-1])
        return done + (self._stream.tell() if self._stream is not None else self.files[-1].stat().st_size)

    def close(self) -> None:
        """Summary and footer: the file is complete. Idempotent."""
        self._finish()

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
