"""The log writer process: records from a `PipeSink` on stdin -> `RunLogWriter` files.

`python -m mcaplog.writer_proc DIR PROCESS [options]`, started by `PipeSink`. It reads framed
records until end-of-file, which comes when the producer closes the pipe or dies (even by
`kill -9`), then finalises the file. SIGINT and SIGTERM do not stop it early: a Ctrl-C reaches
the whole terminal's process group, and the producer then closes the pipe after its last
record, so stopping on the signal would only lose that tail. `--cpus` keeps it off the
producer's CPU: woken by the producer's writes, the kernel would otherwise often run it on the
producer's own CPU and make the producer wait (measured: the lockstep simulation lost a tenth
of its time off-CPU with three writers beside it). Every second of log time (and at
the end) it writes `/<process>/log_stats`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
from typing import BinaryIO

from mcaplog.handoff import CONTROL, RECORD_HEADER
from mcaplog.topics import LOG_STATS_SCHEMA, validate_json
from mcaplog.writer import Attachment, RunLogWriter, WriterOptions

STATS_EVERY_NS = 1_000_000_000


def _read_exact(stream: BinaryIO, n: int) -> bytes | None:
    data = stream.read(n)
    if data is None or len(data) < n:
        return None
    return data


def serve(stream: BinaryIO, writer_args: argparse.Namespace) -> int:
    opts = WriterOptions(flush_interval_ns=writer_args.flush_ns, chunk_bytes=writer_args.chunk_bytes,
                         rotate_bytes=writer_args.rotate_bytes, rotate_ns=writer_args.rotate_ns,
                         compression=writer_args.compression)
    process = writer_args.process
    writer: RunLogWriter | None = None
    metadata: dict[str, dict[str, str]] = {}
    attachments: list[Attachment] = []
    names: list[str] = []
    dropped = 0
    stats_topic = f"/{process}/log_stats"
    next_stats = None
    last_time = 0

    def stats(at_ns: int) -> None:
        assert writer is not None
        body = {"records": writer.records, "dropped": dropped, "bytes": writer.bytes_written}
        validate_json(LOG_STATS_SCHEMA, body)
        writer.write(stats_topic, at_ns, json.dumps(body).encode())

    try:
        while True:
            head = _read_exact(stream, RECORD_HEADER.size)
            if head is None:
                break
            idx, length, log_time = RECORD_HEADER.unpack(head)
            payload = _read_exact(stream, length)
            if payload is None:
                break
            if idx == CONTROL:
                body = json.loads(payload)
                if "metadata" in body:
                    if writer is None:
                        metadata.update(body["metadata"])
                    else:
                        for name, values in body["metadata"].items():
                            writer.add_metadata(name, values)
                if "attachment" in body:
                    a = body["attachment"]
                    attachments.append(Attachment(a["name"], a["media_type"], bytes.fromhex(a["data"])))
                if "dropped" in body:
                    dropped = int(body["dropped"])
                continue
            if writer is None:
                writer = RunLogWriter(writer_args.directory, process, metadata=metadata,
                                      attachments=attachments, options=opts)
                names = [t.name for t in writer.topics]
                next_stats = log_time + STATS_EVERY_NS
            writer.write(names[idx], log_time, payload)
            last_time = max(last_time, log_time)
            if next_stats is not None and log_time >= next_stats:
                stats(log_time)
                next_stats = log_time + STATS_EVERY_NS
    finally:
        if writer is None:  # no record at all: still leave a valid (empty) file behind
            writer = RunLogWriter(writer_args.directory, process, metadata=metadata,
                                  attachments=attachments, options=opts)
        stats(last_time)
        writer.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mcaplog.writer_proc")
    parser.add_argument("directory")
    parser.add_argument("process", choices=["llc", "hlc", "sim"])
    parser.add_argument("--flush-ns", type=int, default=250_000_000)
    parser.add_argument("--chunk-bytes", type=int, default=512 * 1024)
    parser.add_argument("--rotate-bytes", type=int, default=0)
    parser.add_argument("--rotate-ns", type=int, default=0)
    parser.add_argument("--compression", default="zstd")
    parser.add_argument("--cpus", default="", help="comma-separated CPUs to run on (default: any)")
    args = parser.parse_args(argv)
    if args.cpus and hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError, ValueError):  # best effort: never a reason not to log
            os.sched_setaffinity(0, {int(c) for c in args.cpus.split(",")})
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return serve(sys.stdin.buffer, args)


if __name__ == "__main__":
    sys.exit(main())
