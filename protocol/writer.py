"""Writing whole frames to a non-blocking transport, and waiting for bytes: the link shells'
two I/O helpers (used by both daemons, never by the tick)."""

from __future__ import annotations

import select
import time
from collections import deque

from protocol.transport import Transport

MAX_WAIT_S = 0.001  # the longest a shell sleeps while bytes wait to be written, or polls without an fd


class LinkWriter:
    """Whole frames onto a non-blocking transport, in order, never blocking.

    `Transport.write` may accept only part of what it is offered; the rest of a started frame
    is kept and finished first (a frame cut in two would be garbage on the wire). Frames not
    yet started wait in a queue bounded by `max_backlog` bytes; beyond it the oldest are
    dropped. `send_urgent` (the sensor frame) never waits behind queued frames: the ones not
    started yet are dropped (counted) instead of overtaken, because both sides drop a frame
    that arrives out of sequence as stale, while a dropped one is only a sequence gap (state
    is superseded next period, transactions are retransmitted).
    """

    def __init__(self, transport: Transport, max_backlog: int = 1024) -> None:
        self.transport = transport
        self.max_backlog = max_backlog
        self._partial = b""
        self._queue: deque[bytes] = deque()
        self._queued_bytes = 0
        self.frames_sent = 0  # frames fully written
        self.frames_dropped = 0
        self.short_writes = 0  # writes that took less than offered

    @property
    def pending_bytes(self) -> int:
        return len(self._partial) + self._queued_bytes

    def send(self, frame: bytes) -> None:
        self._queue.append(frame)
        self._queued_bytes += len(frame)
        while self._queued_bytes > self.max_backlog and len(self._queue) > 1:
            self._queued_bytes -= len(self._queue.popleft())
            self.frames_dropped += 1
        self.flush()

    def send_urgent(self, frame: bytes) -> None:
        self.flush()
        if self._queue:
            self.frames_dropped += len(self._queue)
            self._queue.clear()
            self._queued_bytes = 0
        self.send(frame)

    def flush(self) -> None:
        write = self.transport.write
        if self._partial:
            n = write(self._partial)
            if n < len(self._partial):
                self.short_writes += 1
                self._partial = self._partial[n:]
                return
            self._partial = b""
            self.frames_sent += 1
        while self._queue:
            frame = self._queue[0]
            n = write(frame)
            if n == 0:
                return  # not started: still droppable
            self._queue.popleft()
            self._queued_bytes -= len(frame)
            if n < len(frame):
                self.short_writes += 1
                self._partial = frame[n:]
                return
            self.frames_sent += 1

    def counters(self) -> dict[str, int]:
        return {"frames_sent": self.frames_sent, "frames_dropped": self.frames_dropped,
                "short_writes": self.short_writes, "pending_bytes": self.pending_bytes}


def wait_readable(transport: Transport, timeout_s: float) -> None:
    """Sleep until bytes may be there or `timeout_s` passes; polls when there is no fd."""
    if timeout_s <= 0:
        return
    fd = transport.fileno()
    if fd is None:
        time.sleep(min(timeout_s, MAX_WAIT_S))
    else:
        select.select([fd], [], [], timeout_s)
