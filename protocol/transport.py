"""Real byte transports: thin, non-blocking shells over pyserial URLs, raw fds and pty pairs.

Every `Transport` has the same contract: `write` never blocks and returns how many bytes were
accepted (the rest are counted in `write_short`, the caller decides what to do with them);
`read` never blocks and returns b"" when nothing is there. The framing is COBS-delimited, so a
reader just takes whatever bytes have arrived; nothing here uses pyserial's
`inter_byte_timeout` (frame timing is the protocol's business, not the driver's).

pyserial 3.5 quirks handled here (each checked against its source):

- A POSIX port or socket opened with `write_timeout=0` spins forever inside `write()` on
  EAGAIN when the OS buffer is full (pyserial issue #280). `SerialTransport` therefore asks
  `select` whether the fd is writable before writing; a writable fd takes at least one byte.
- `loop://` with `write_timeout=0` refuses every write (it compares the write's wire time with
  the timeout), and with no timeout it blocks when its 4096-byte queue is full. For `loop://`
  the timeout is lifted and writes are clipped to the queue's free space.
- `rfc2217://` writes go through `socket.sendall` on the handler's own socket, so a write can
  wait for TCP window space; there is no public way around that.
"""

from __future__ import annotations

import errno
import io
import os
import select
import termios
from abc import ABC, abstractmethod
from collections.abc import Callable
from types import TracebackType
from typing import Any

import serial
from serial.urlhandler import protocol_loop

from protocol.emulator import LinkError

Buffer = bytes | bytearray | memoryview


class TransportError(LinkError):
    """A transport cannot be opened or used; names the port/URL and the OS's reason."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"{name}: {reason}")
        self.name = name
        self.reason = reason


class Transport(ABC):
    """A non-blocking byte pipe with counters. Subclasses implement the three hooks."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.bytes_in = 0
        self.bytes_out = 0
        self.write_short = 0  # bytes a full buffer refused
        self.low_latency = False
        self.notes: list[str] = []  # what was tried and refused (low latency, ...); never fatal
        self._closed = False

    def write(self, data: Buffer) -> int:
        """Offer `data`; return how many bytes were accepted. Never blocks."""
        if self._closed:
            raise TransportError(self.name, "write on a closed transport")
        if not data:
            return 0
        n = self._write(data)
        self.bytes_out += n
        self.write_short += len(data) - n
        return n

    def read(self, max_bytes: int = 4096) -> bytes:
        """Up to `max_bytes` bytes that have arrived, b"" when none. Never blocks."""
        if self._closed:
            raise TransportError(self.name, "read on a closed transport")
        if max_bytes < 1:
            raise TransportError(self.name, f"read: expected max_bytes >= 1, got {max_bytes}")
        data = self._read(max_bytes)
        self.bytes_in += len(data)
        return data

    def fileno(self) -> int | None:
        """An fd that selects readable when bytes arrive, or None (then poll)."""
        return None

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._close()

    def counters(self) -> dict[str, int]:
        return {"bytes_in": self.bytes_in, "bytes_out": self.bytes_out, "write_short": self.write_short}

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}{' closed' if self._closed else ''}>"

    @abstractmethod
    def _write(self, data: Buffer) -> int: ...

    @abstractmethod
    def _read(self, max_bytes: int) -> bytes: ...

    @abstractmethod
    def _close(self) -> None: ...


class SerialTransport(Transport):
    """A pyserial port (any URL) opened with timeout=0; see the module docstring for the quirks."""

    def __init__(self, port: Any, name: str) -> None:
        super().__init__(name)
        self._port = port
        self._fd: int | None = None
        try:
            self._fd = int(port.fileno())
        except (AttributeError, io.UnsupportedOperation, serial.SerialException, OSError):
            self._fd = None
        self._loop = isinstance(port, protocol_loop.Serial)
        if self._loop:
            port.write_timeout = None  # see the module docstring; writes are clipped instead

    def fileno(self) -> int | None:
        return self._fd

    def try_low_latency(self) -> bool:
        """Ask the driver for low-latency mode (ASYNC_LOW_LATENCY: FTDI's 1 ms latency timer)."""
        setter: Callable[[bool], None] | None = getattr(self._port, "set_low_latency_mode", None)
        if setter is None:
            self.notes.append(f"low-latency mode: not offered by {type(self._port).__module__}")
            return False
        try:
            setter(True)
        except (ValueError, OSError, NotImplementedError, serial.SerialException) as exc:
            # ptys, sockets and many drivers have no TIOCSSERIAL: record why, carry on.
            self.notes.append(f"low-latency mode refused: {exc}")
            return False
        self.low_latency = True
        return True

    def _write(self, data: Buffer) -> int:
        if self._fd is not None:
            _, writable, _ = select.select([], [self._fd], [], 0)
            if not writable:
                return 0
        elif self._loop:
            free = self._port.buffer_size - self._port.in_waiting
            if free <= 0:
                return 0
            data = data[:free]
        try:
            n = self._port.write(data)
        except serial.SerialTimeoutException:
            return 0
        except (serial.SerialException, OSError) as exc:
            raise TransportError(self.name, f"write failed: {exc}") from exc
        return int(n or 0)

    def _read(self, max_bytes: int) -> bytes:
        try:
            return bytes(self._port.read(max_bytes))
        except (serial.SerialException, OSError) as exc:
            # pyserial's "readiness to read but returned no data" is an unplugged device.
            raise TransportError(self.name, f"read failed: {exc}") from exc

    def _close(self) -> None:
        try:
            self._port.close()
        except (serial.SerialException, OSError) as exc:
            self.notes.append(f"close: {exc}")


class FdTransport(Transport):
    """A raw file descriptor (a pty master, a pipe), switched to non-blocking."""

    def __init__(self, fd: int, name: str, *, own: bool = True) -> None:
        super().__init__(name)
        self._fd = fd
        self._own = own
        os.set_blocking(fd, False)

    def fileno(self) -> int | None:
        return self._fd

    def _write(self, data: Buffer) -> int:
        try:
            return os.write(self._fd, data)
        except BlockingIOError:
            return 0
        except OSError as exc:
            raise TransportError(self.name, f"write failed: {exc}") from exc

    def _read(self, max_bytes: int) -> bytes:
        try:
            data = os.read(self._fd, max_bytes)
        except BlockingIOError:
            return b""
        except OSError as exc:
            # EIO on a pty master: nobody holds the slave open (see pty_pair, which prevents it).
            raise TransportError(self.name, f"read failed: {exc}") from exc
        if not data:
            raise TransportError(self.name, "read failed: end of stream (the other side closed)")
        return data

    def _close(self) -> None:
        if self._own:
            os.close(self._fd)


class LoopbackTransport(Transport):
    """One end of an in-memory duplex pipe (`loopback_pair`), for tests and in-process use."""

    def __init__(self, name: str, capacity: int) -> None:
        super().__init__(name)
        self._capacity = capacity
        self._inbox = bytearray()
        self.peer: LoopbackTransport | None = None

    def _write(self, data: Buffer) -> int:
        peer = self.peer
        if peer is None or peer.closed:
            raise TransportError(self.name, "write failed: the other end is closed")
        n = min(len(data), self._capacity - len(peer._inbox))
        if n > 0:
            peer._inbox += data[:n]
        return max(n, 0)

    def _read(self, max_bytes: int) -> bytes:
        data = bytes(self._inbox[:max_bytes])
        # delete what was copied, not max_bytes: a writer thread may have appended meanwhile
        del self._inbox[:len(data)]
        return data

    def _close(self) -> None:
        self._inbox.clear()


def loopback_pair(capacity: int = 4096, names: tuple[str, str] = ("loopback-a", "loopback-b")
                  ) -> tuple[LoopbackTransport, LoopbackTransport]:
    """Two connected in-memory transports; each buffers at most `capacity` unread bytes."""
    if capacity < 1:
        raise ValueError(f"loopback_pair: expected capacity >= 1, got {capacity}")
    a, b = LoopbackTransport(names[0], capacity), LoopbackTransport(names[1], capacity)
    a.peer, b.peer = b, a
    return a, b


LISTEN_SCHEME = "tcp-listen://"
DIAL_SCHEME = "tcp://"
REDIAL_S = 0.5


class _TcpStream(Transport):
    """What both ends of a TCP link share: one connected socket or none (`_conn`), non-blocking
    send and receive, and the connection's loss. Without a connection, writes are discarded
    whole (counted in `dropped_unconnected`), as bytes on a serial line nobody listens to, so
    nothing stale is queued for the next peer; reads return b"". Each subclass says how a
    connection comes about (`_connect`, called before every read and write: never waits) and
    what follows its loss (`_lost`)."""

    GONE = "link gone"  # the note of a lost connection

    def __init__(self, url: str) -> None:
        import socket

        super().__init__(url)
        self._socket = socket
        self._conn: Any = None
        self.disconnects = 0
        self.dropped_unconnected = 0

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def _connect(self) -> None: ...

    def _lost(self) -> None: ...

    def _drop(self, why: str) -> None:
        if self._conn is not None:
            self._forget(why)
            self._lost()

    def _forget(self, why: str) -> None:
        """Close the lost connection and count it (without `_lost`'s follow-up)."""
        self._conn.close()
        self._conn = None
        self.disconnects += 1
        if len(self.notes) < 32:
            self.notes.append(f"{self.GONE}: {why}")

    def _write(self, data: Buffer) -> int:
        self._connect()
        if self._conn is None:
            self.dropped_unconnected += len(data)
            return len(data)
        try:
            return int(self._conn.send(data, self._socket.MSG_DONTWAIT))
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError as exc:  # EPIPE, ECONNRESET: the peer went; the bytes go nowhere
            self._drop(str(exc))
            return len(data)

    def _read(self, max_bytes: int) -> bytes:
        self._connect()
        if self._conn is None:
            return b""
        try:
            data = self._conn.recv(max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self._drop(str(exc))
            return b""
        if not data:
            self._drop("closed by the peer")
        return bytes(data)

    def _close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None


class TcpListenTransport(_TcpStream):
    """`tcp-listen://HOST:PORT`: the listening end of a TCP link (pyserial's `socket://` only
    dials). One peer at a time; when it goes (closed, reset), the next connection is accepted,
    so a restarted or reconnected peer finds the daemon without restarting it. A second peer
    while one is connected is accepted and closed at once (counted in `refused`). Accepting
    happens in `read` and `write`; `fileno` is the peer's socket, or the listening one
    (readable when a peer is waiting). Use the protocol's authentication
    (`link.auth_key_file`) on any network a stranger can reach."""

    GONE = "peer gone"

    def __init__(self, url: str) -> None:
        super().__init__(url)
        hostport = url[len(LISTEN_SCHEME):]
        host, sep, port_text = hostport.rpartition(":")
        if not sep or not port_text.isdigit() or not 0 <= int(port_text) < 65536:
            raise TransportError(url, "expected tcp-listen://HOST:PORT (PORT 0..65535; 0: any free port)")
        try:
            lsock = self._socket.create_server((host.strip("[]") or "0.0.0.0", int(port_text)),
                                               reuse_port=False)
        except OSError as exc:
            raise TransportError(url, f"cannot listen: {exc.strerror or exc}") from exc
        lsock.setblocking(False)
        self._listen = lsock
        self.address = lsock.getsockname()
        self.accepted = 0
        self.refused = 0

    def fileno(self) -> int | None:
        return int((self._conn or self._listen).fileno())

    def _connect(self) -> None:
        """Accept what is waiting: the first as the peer, any other refused."""
        while True:
            try:
                conn, _ = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.notes.append(f"accept: {exc}")
                return
            if self._conn is not None and self._peer_alive():
                self.refused += 1
                conn.close()
                continue
            conn.setblocking(False)
            conn.setsockopt(self._socket.IPPROTO_TCP, self._socket.TCP_NODELAY, 1)
            self._conn = conn
            self.accepted += 1

    def _peer_alive(self) -> bool:
        """Whether the current peer is still there, asked without taking its bytes: a peer that
        closed its end (a restarted HLC's predecessor) may not have been read since, and its
        successor, already waiting, must not be refused for it (on a loaded machine the new
        connection often arrives before the link thread has read the old one's end)."""
        try:
            alive = bool(self._conn.recv(1, self._socket.MSG_PEEK | self._socket.MSG_DONTWAIT))
        except (BlockingIOError, InterruptedError):
            return True  # connected, nothing to read
        except OSError as exc:
            self._forget(str(exc))
            return False
        if not alive:
            self._forget("closed by the peer")
        return alive

    def _lost(self) -> None:
        self._connect()  # a reconnect may already be waiting

    def counters(self) -> dict[str, int]:
        return {**super().counters(), "accepted": self.accepted, "disconnects": self.disconnects,
                "refused": self.refused, "dropped_unconnected": self.dropped_unconnected}

    def _close(self) -> None:
        super()._close()
        self._listen.close()


class TcpDialTransport(_TcpStream):
    """`tcp://HOST:PORT`: the dialling end of a TCP link that redials when the link goes
    (pyserial's `socket://` gives up: a cut network link would need the daemon restarted). The
    connect is non-blocking and retried every REDIAL_S while there is no connection; meanwhile
    the link behaves as a cut serial line (`_TcpStream`), and the protocol's watchdog and
    handshake do the rest. `fileno` is None while not connected (the caller then polls)."""

    def __init__(self, url: str, clock: Callable[[], float] | None = None) -> None:
        import time

        super().__init__(url)
        host, sep, port_text = url[len(DIAL_SCHEME):].rpartition(":")
        if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
            raise TransportError(url, "expected tcp://HOST:PORT (PORT 1..65535)")
        self._target = (host.strip("[]"), int(port_text))
        self._clock = clock or time.monotonic
        self._pending: Any = None  # a connect in progress
        self._next_try = 0.0
        self.connects = 0
        self._connect()

    def fileno(self) -> int | None:
        return int(self._conn.fileno()) if self._conn is not None else None

    def _connect(self) -> None:
        """Start a non-blocking connect, or see whether the one in progress has finished."""
        if self._conn is not None:
            return
        s = self._socket
        if self._pending is None:
            if self._clock() < self._next_try:
                return
            self._next_try = self._clock() + REDIAL_S
            try:
                infos = s.getaddrinfo(*self._target, type=s.SOCK_STREAM)
            except OSError as exc:
                if len(self.notes) < 32:
                    self.notes.append(f"resolve: {exc}")
                return
            family, kind, proto, _, addr = infos[0]
            sock = s.socket(family, kind, proto)
            sock.setblocking(False)
            err = sock.connect_ex(addr)
            if err not in (0, errno.EINPROGRESS, errno.EAGAIN, errno.EALREADY):
                sock.close()  # refused or unreachable now: the next try in REDIAL_S
                return
            self._pending = sock
        _, writable, _ = select.select([], [self._pending], [], 0)
        if not writable:
            return
        sock, self._pending = self._pending, None
        if sock.getsockopt(s.SOL_SOCKET, s.SO_ERROR):
            sock.close()
            return
        sock.setsockopt(s.IPPROTO_TCP, s.TCP_NODELAY, 1)
        self._conn = sock
        self.connects += 1

    def _lost(self) -> None:
        self._next_try = self._clock() + REDIAL_S

    def counters(self) -> dict[str, int]:
        return {**super().counters(), "connects": self.connects, "disconnects": self.disconnects,
                "dropped_unconnected": self.dropped_unconnected}

    def _close(self) -> None:
        super()._close()
        if self._pending is not None:
            self._pending.close()
            self._pending = None


def open_port(url: str, baud: int = 115200, low_latency: bool = True) -> Transport:
    """Open any pyserial URL or device path, `tcp-listen://HOST:PORT` (`TcpListenTransport`) or
    `tcp://HOST:PORT` (`TcpDialTransport`, redialling), non-blocking. Raises TransportError
    naming `url`."""
    if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
        raise TransportError(url, f"expected a baud rate > 0, got {baud!r}")
    if url.lower().startswith(LISTEN_SCHEME):
        return TcpListenTransport(url)
    if url.lower().startswith(DIAL_SCHEME):
        return TcpDialTransport(url)
    try:
        port = serial.serial_for_url(url, baudrate=baud, timeout=0, write_timeout=0, do_not_open=False)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise TransportError(url, f"cannot open: {exc}") from exc
    transport = SerialTransport(port, url)
    if low_latency:
        transport.try_low_latency()
    else:
        transport.notes.append("low-latency mode: not requested")
    return transport


# -- pseudo-terminals ------------------------------------------------------------------------


def set_raw(fd: int) -> None:
    """Put a tty into raw mode: 8-bit clean, no echo, no line discipline, no CR/LF translation.

    Wider than `tty.setraw` (3.11): also clears INLCR/IGNCR/IGNBRK/PARMRK/IXOFF/IXANY, any of
    which would alter or swallow bytes of a binary protocol, and sets CLOCAL so no modem line
    can hang the link up.
    """
    iflag, oflag, cflag, lflag, ispeed, ospeed, cc = termios.tcgetattr(fd)
    iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
               | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY
               | termios.INPCK)
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag = (cflag & ~(termios.CSIZE | termios.PARENB)) | termios.CS8 | termios.CREAD | termios.CLOCAL
    cc[termios.VMIN] = 1
    cc[termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, ispeed, ospeed, cc])


class PtyPair:
    """Two raw pseudo-terminals: one per local process, joined by whoever holds the masters.

    Process A opens `path_a`, process B opens `path_b` (`open_port(path)`); the relay reads and
    writes `master_a` / `master_b`. The slaves stay open here so that a master never reads EIO
    while a process has not opened its side yet or is restarting, and the raw settings persist.
    A class, not a bare tuple of fds: `close` must be idempotent, and closing an fd number twice
    could close an unrelated file that reused it.
    """

    __slots__ = ("_closed", "master_a", "master_b", "path_a", "path_b", "slave_a", "slave_b")

    def __init__(self, a: tuple[int, int, str], b: tuple[int, int, str]) -> None:
        self.master_a, self.slave_a, self.path_a = a
        self.master_b, self.slave_b, self.path_b = b
        self._closed = False

    @property
    def paths(self) -> tuple[str, str]:
        """The slave paths, one for each process."""
        return self.path_a, self.path_b

    @property
    def closed(self) -> bool:
        return self._closed

    def transports(self) -> tuple[FdTransport, FdTransport]:
        """The two masters as transports; the pair keeps ownership of the fds (close the pair)."""
        return (FdTransport(self.master_a, f"pty-master:{self.path_a}", own=False),
                FdTransport(self.master_b, f"pty-master:{self.path_b}", own=False))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for fd in (self.master_a, self.master_b, self.slave_a, self.slave_b):
            os.close(fd)

    def __repr__(self) -> str:
        return f"<PtyPair {self.path_a} {self.path_b}{' closed' if self._closed else ''}>"


def _open_pty() -> tuple[int, int, str]:
    master, slave = os.openpty()
    try:
        set_raw(slave)
        os.set_blocking(master, False)
        return master, slave, os.ttyname(slave)
    except OSError:
        os.close(master)
        os.close(slave)
        raise


def pty_pair() -> PtyPair:
    """Create two raw ptys for two local processes; raises TransportError if the OS refuses."""
    try:
        master_a, slave_a, path_a = _open_pty()
    except OSError as exc:
        raise TransportError("pty", f"cannot create a pseudo-terminal: {exc}") from exc
    try:
        master_b, slave_b, path_b = _open_pty()
    except OSError as exc:
        os.close(master_a)
        os.close(slave_a)
        raise TransportError("pty", f"cannot create a pseudo-terminal: {exc}") from exc
    return PtyPair((master_a, slave_a, path_a), (master_b, slave_b, path_b))
