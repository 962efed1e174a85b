"""Hand encoded records from a controller to its log writer without ever waiting for it.

A producer calls `sink.put(topic, log_time_ns, payload)`; the sink returns at once. Two sinks:

- `PipeSink`: the writer runs in its own process (`python -m mcaplog.writer_proc`), so its
  compression and file I/O never hold this process's GIL. Records are framed into a bounded
  userspace buffer and written to a non-blocking pipe; when the writer falls behind and the
  buffer is full, the record is dropped and counted (`dropped`), and the count is reported
  in-band (the writer logs it on `/<process>/log_stats`). With `blocking=True` (lockstep
  simulation, where no deadline exists and nothing may be lost) a full buffer waits instead.
  If the controller dies, even by `kill -9`, the writer sees end-of-file and finalises the
  file: nothing that reached the pipe is lost.
- `InlineSink`: writes straight into a `RunLogWriter` in this process (tests, tools).

Neither is called from the tick: the LLC's tick hands fixed-size frames to `llc.frames`'
queue, and the link thread encodes them and puts them here.

Wire format of the pipe, little-endian: u16 topic index (position in the process's catalog;
0xFFFF = a control record whose payload is JSON), u32 payload length, u64 log time (ns), payload.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import struct
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from mcaplog.errors import LogError
from mcaplog.topics import Process, topics_of
from mcaplog.writer import Attachment, RunLogWriter, WriterOptions

RECORD_HEADER = struct.Struct("<HIQ")
_pack_header = RECORD_HEADER.pack
CONTROL = 0xFFFF
BUFFER_BYTES = 4 * 1024 * 1024  # what the sink holds while the writer is behind (seconds of data)
WRITE_AT = 16 * 1024  # buffered bytes that trigger a write to the pipe
# `pump` sends at most this often in log time (and `put` whenever WRITE_AT is reached): each
# write wakes the writer, and the kernel likes to wake it on the producer's own CPU, which
# then waits; once per period cost the lockstep simulation a fifth of its speed. 50 ms is
# far inside the 250 ms a crash may lose.
PUMP_INTERVAL_NS = 50_000_000


class LogSink(Protocol):
    dropped: int
    records: int

    def put(self, topic: str, log_time_ns: int, payload: bytes) -> bool: ...
    def pump(self) -> None: ...
    def add_metadata(self, name: str, values: dict[str, str]) -> None: ...
    def end(self) -> None: ...
    def close(self) -> int: ...


class InlineSink:
    """Writes each record at once (no process, no buffer): for tests and tools."""

    def __init__(self, writer: RunLogWriter) -> None:
        self.writer = writer
        self.dropped = 0
        self.records = 0

    def put(self, topic: str, log_time_ns: int, payload: bytes) -> bool:
        self.writer.write(topic, log_time_ns, payload)
        self.records += 1
        return True

    def pump(self) -> None:
        pass

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self.writer.add_metadata(name, values)

    def end(self) -> None:
        pass

    def close(self) -> int:
        self.writer.close()
        return 0


class PipeSink:
    """Feeds a writer process through a pipe. One producer thread; `put` never blocks unless
    `blocking`. Call `pump()` now and then (once per period) so a quiet producer's tail goes
    out; `close()` sends everything, ends the pipe and waits for the writer to finish."""

    def __init__(self, directory: str | Path, process: Process, *, metadata: dict[str, dict[str, str]],
                 attachments: Sequence[Attachment] = (), options: WriterOptions | None = None,
                 blocking: bool = False, buffer_bytes: int = BUFFER_BYTES,
                 cpus: frozenset[int] | None = None) -> None:
        self.process = process
        self.index = {t.name: i for i, t in enumerate(topics_of(process))}
        self.blocking = blocking
        self.buffer_bytes = buffer_bytes
        self.dropped = 0
        self.records = 0
        self.bytes_sent = 0
        self.writer_cpu_s: float | None = None  # the writer process's CPU time, once closed
        self._reported_drops = 0
        self._buf = bytearray()
        self._newest_ns = 0  # the newest log time put
        self._sent_ns = 0  # the newest log time when the buffer last went out
        opts = options or WriterOptions()
        # records reach the writer up to PUMP_INTERVAL_NS late, so it flushes that much sooner:
        # what a crash of both loses stays within the configured flush interval
        flush_ns = max(10_000_000, opts.flush_interval_ns - PUMP_INTERVAL_NS)
        cmd = [sys.executable, "-m", "mcaplog.writer_proc", str(directory), process,
               "--flush-ns", str(flush_ns), "--chunk-bytes", str(opts.chunk_bytes),
               "--rotate-bytes", str(opts.rotate_bytes), "--rotate-ns", str(opts.rotate_ns),
               "--compression", opts.compression,
               *(["--cpus", ",".join(str(c) for c in sorted(cpus))] if cpus else [])]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, start_new_session=True)
        if cpus and hasattr(os, "sched_setaffinity"):
            # at once, from here: its interpreter start-up (a third of a second of CPU) must not
            # run on the producer's CPU either; the writer repeats it itself (`--cpus`)
            with contextlib.suppress(OSError):
                os.sched_setaffinity(self._proc.pid, cpus)
        assert self._proc.stdin is not None
        self._fd = self._proc.stdin.fileno()
        os.set_blocking(self._fd, False)
        self._closed = False
        self._control({"metadata": metadata})
        for att in attachments:
            self._control({"attachment": {"name": att.name, "media_type": att.media_type,
                                          "data": att.data.hex()}})

    # ---- producer side ----------------------------------------------------------------------
    def put(self, topic: str, log_time_ns: int, payload: bytes) -> bool:
        idx = self.index.get(topic)
        if idx is None:
            raise LogError(f"{self.process} log has no topic {topic!r}")
        buf = self._buf
        size = len(payload)
        # the common case, as `_frame` does it, in one call: room in the buffer, no drop to report
        if (self._closed or len(buf) + RECORD_HEADER.size + size > self.buffer_bytes
                or self.dropped != self._reported_drops):
            return self._frame(idx, log_time_ns, payload)
        buf += _pack_header(idx, size, log_time_ns)
        buf += payload
        self.records += 1
        if log_time_ns > self._newest_ns:
            self._newest_ns = log_time_ns
        if len(buf) >= WRITE_AT:
            self._send(wait=False)
        return True

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self._control({"metadata": {name: values}})

    def _control(self, body: dict[str, Any]) -> None:
        payload = json.dumps(body).encode()
        if not self._frame(CONTROL, 0, payload, force=True):
            raise LogError(f"{self.process} log writer is not taking records")

    def _frame(self, idx: int, log_time_ns: int, payload: bytes, force: bool = False) -> bool:
        if self._closed:
            raise LogError(f"{self.process} log is closed")
        size = RECORD_HEADER.size + len(payload)
        if len(self._buf) + size > self.buffer_bytes and not force:
            self._send(wait=self.blocking)
            if len(self._buf) + size > self.buffer_bytes:
                self.dropped += 1
                return False
        if self.dropped != self._reported_drops and idx != CONTROL:
            self._reported_drops = self.dropped
            self._frame(CONTROL, 0, json.dumps({"dropped": self.dropped}).encode(), force=True)
        self._buf += RECORD_HEADER.pack(idx, len(payload), log_time_ns)
        self._buf += payload
        if idx != CONTROL:
            self.records += 1
            if log_time_ns > self._newest_ns:
                self._newest_ns = log_time_ns
        if len(self._buf) >= WRITE_AT:
            self._send(wait=False)
        return True

    def pump(self) -> None:
        """Write what the pipe takes, if PUMP_INTERVAL_NS of log time has passed since the
        last write (never waits)."""
        if self._buf and self._newest_ns - self._sent_ns >= PUMP_INTERVAL_NS:
            self._send(wait=False)

    def _send(self, wait: bool) -> None:
        while self._buf:
            try:
                n = os.write(self._fd, self._buf)
            except BlockingIOError:
                n = 0
            except BrokenPipeError:
                raise LogError(f"{self.process} log writer exited "
                               f"(status {self._proc.poll()})") from None
            if n:
                del self._buf[:n]
                self.bytes_sent += n
                self._sent_ns = self._newest_ns
                continue
            if not wait:
                return
            select.select([], [self._fd], [], 1.0)

    def end(self) -> None:
        """Send the rest and end the pipe: the writer finishes the file (`close` waits for it)."""
        if self._closed:
            return
        if self.dropped != self._reported_drops:
            self._reported_drops = self.dropped
            self._frame(CONTROL, 0, json.dumps({"dropped": self.dropped}).encode(), force=True)
        try:
            self._send(wait=True)
        finally:
            self._closed = True
            assert self._proc.stdin is not None
            with contextlib.suppress(BrokenPipeError):
                self._proc.stdin.close()

    def close(self, timeout_s: float = 30.0) -> int:
        """`end`, then wait for the writer to finalise the file. Its exit status."""
        if self._proc.returncode is not None:
            return self._proc.returncode
        self.end()
        # reap it ourselves (os.wait4) for its CPU time: what the writer cost, for `bench logger`
        deadline = time.monotonic() + timeout_s
        while True:
            pid, status, usage = os.wait4(self._proc.pid, os.WNOHANG)
            if pid:
                self.writer_cpu_s = usage.ru_utime + usage.ru_stime
                self._proc.returncode = os.waitstatus_to_exitcode(status)
                return self._proc.returncode
            if time.monotonic() > deadline:
                self._proc.kill()
                self._proc.wait()
                raise LogError(f"{self.process} log writer did not finish within {timeout_s} s")
            time.sleep(0.005)
