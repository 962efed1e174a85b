"""Transports (`protocol.transport`) and the relay (`protocol.relay`) on real fds, ptys and sockets.

Real-pty tests wait on select with generous timeouts for bytes to arrive, but every assertion is
about which bytes arrived and when in *emulated* time (an injected clock), never about speed.
"""

from __future__ import annotations

import fcntl
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any

import pytest

from protocol.emulator import EmulatedLine, EmulatedLink, LineConfig
from protocol.relay import Relay, main
from protocol.transport import (
    FdTransport,
    Transport,
    TransportError,
    loopback_pair,
    open_port,
    pty_pair,
)

TIMEOUT_S = 20.0  # generous: only a hung or broken transport ever gets near it
ALL_BYTES = bytes(range(256))


def read_exactly(t: Transport, n: int, timeout_s: float = TIMEOUT_S) -> bytes:
    """Read until n bytes have arrived, waiting on select; fail (not hang) if they never do."""
    fd = t.fileno()
    assert fd is not None
    got = b""
    while len(got) < n:
        ready, _, _ = select.select([fd], [], [], timeout_s)
        assert ready, f"{t.name}: expected {n} bytes, got {len(got)} before giving up"
        got += t.read(n - len(got))
    return got


def wait_readable_count(fd: int, n: int) -> None:
    """Block until the fd has at least n unread bytes (FIONREAD), so one read() takes them all."""
    while True:
        have = struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
        if have >= n:
            return
        ready, _, _ = select.select([fd], [], [], TIMEOUT_S)
        assert ready, f"expected {n} bytes pending on fd {fd}, got {have}"


class FakeClock:
    def __init__(self, now: int = 0) -> None:
        self.now = now

    def __call__(self) -> int:
        return self.now


@pytest.fixture
def relay_clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def ptys() -> Iterator[tuple[str, str, FdTransport, FdTransport]]:
    pair = pty_pair()
    master_a, master_b = pair.transports()
    yield pair.path_a, pair.path_b, master_a, master_b
    pair.close()


# ---- open_port -------------------------------------------------------------------------------
def test_loop_url_round_trip_through_open_port() -> None:
    with open_port("loop://") as t:
        assert t.write(ALL_BYTES) == 256
        assert t.read() == ALL_BYTES
        assert t.read() == b""
        assert t.counters() == {"bytes_in": 256, "bytes_out": 256, "write_short": 0}
        assert not t.low_latency and any("low-latency" in note for note in t.notes)
        assert t.fileno() is None


def test_loop_write_is_clipped_to_the_queue_not_blocked_or_refused() -> None:
    with open_port("loop://") as t:
        assert t.write(bytes(5000)) == 4096
        assert t.write(b"x") == 0
        assert t.write_short == 905
        assert len(t.read(10_000)) == 4096


@pytest.mark.parametrize(("url", "reason"), [
    ("bogus://somewhere", "not known"),
    ("/dev/robot3-no-such-port", "No such file"),
])
def test_a_bad_url_or_device_names_it_and_the_reason(url: str, reason: str) -> None:
    with pytest.raises(TransportError) as info:
        open_port(url)
    assert info.value.name == url
    assert str(info.value).startswith(f"{url}: cannot open") and reason in str(info.value)


def test_a_refused_socket_names_the_url() -> None:
    with socket.socket() as s:  # a port that was free a moment ago: nobody listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"socket://127.0.0.1:{port}"
    with pytest.raises(TransportError, match=rf"^{url}: cannot open.*refused"):
        open_port(url)


@pytest.mark.parametrize("baud", [0, -1, True])
def test_a_bad_baud_rate_is_refused_with_what_was_got(baud: int) -> None:
    with pytest.raises(TransportError, match=rf"loop://: expected a baud rate > 0, got {baud!r}"):
        open_port("loop://", baud=baud)


def test_socket_url_round_trip() -> None:
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        t = open_port(f"socket://127.0.0.1:{server.getsockname()[1]}")
        peer, _ = server.accept()
        with t, peer:
            assert t.read() == b""
            assert t.write(ALL_BYTES) == 256
            got = b""
            while len(got) < 256:
                got += peer.recv(256)
            assert got == ALL_BYTES
            peer.sendall(ALL_BYTES[::-1])
            assert read_exactly(t, 256) == ALL_BYTES[::-1]
            assert any("low-latency" in note for note in t.notes)


def test_spy_url_logs_the_traffic_and_passes_it_unchanged(
        ptys: tuple[str, str, FdTransport, FdTransport], tmp_path: os.PathLike[str]) -> None:
    path_a, _, master_a, _ = ptys
    log = os.path.join(tmp_path, "spy.txt")
    with open_port(f"spy://{path_a}?file={log}") as t:
        assert t.write(b"\x00\x7e\xff") == 3
        assert read_exactly(master_a, 3) == b"\x00\x7e\xff"
    with open(log) as f:
        assert "00 7E FF" in f.read().upper()


# ---- ptys ------------------------------------------------------------------------------------
def test_pty_slaves_are_raw() -> None:
    pair = pty_pair()
    try:
        iflag, oflag, cflag, lflag, _, _, cc = termios.tcgetattr(pair.slave_a)
        assert not lflag & (termios.ECHO | termios.ICANON | termios.ISIG | termios.IEXTEN)
        assert not iflag & (termios.ICRNL | termios.INLCR | termios.IGNCR | termios.IXON | termios.ISTRIP)
        assert not oflag & termios.OPOST
        assert cflag & termios.CSIZE == termios.CS8 and not cflag & termios.PARENB
        assert cc[termios.VMIN] == 1 and cc[termios.VTIME] == 0
        assert pair.paths == (pair.path_a, pair.path_b) and pair.path_a != pair.path_b
    finally:
        pair.close()
        pair.close()  # idempotent
    assert pair.closed


@pytest.mark.parametrize("opener", ["os.open", "open_port"])
def test_a_pty_pair_carries_every_byte_both_ways_unchanged(
        ptys: tuple[str, str, FdTransport, FdTransport], opener: str) -> None:
    path_a, _, master_a, _ = ptys
    # os.open: the pair's own raw mode alone; open_port: as a daemon would open it (pyserial).
    side: Transport = (FdTransport(os.open(path_a, os.O_RDWR | os.O_NOCTTY), path_a)
                       if opener == "os.open" else open_port(path_a))
    with side:
        payload = ALL_BYTES + b"\r\n\n\r\x03\x04\x11\x13\x1a\x7f" + ALL_BYTES[::-1]
        assert master_a.write(payload) == len(payload)
        assert read_exactly(side, len(payload)) == payload  # no CR/LF mapping, no ^C/^D/XON
        assert side.write(payload) == len(payload)
        # FIFO: an echo of the first payload would arrive at the master before this one.
        assert read_exactly(master_a, len(payload)) == payload


def test_non_blocking_reads_return_empty_when_nothing_is_there(
        ptys: tuple[str, str, FdTransport, FdTransport]) -> None:
    path_a, _, master_a, master_b = ptys
    with open_port(path_a) as side:
        assert side.read() == b""
        assert master_a.read() == b""
        assert master_b.read() == b""
        assert side.counters()["bytes_in"] == 0


def test_a_pty_write_never_blocks_when_nobody_reads(
        ptys: tuple[str, str, FdTransport, FdTransport]) -> None:
    path_a, *_ = ptys
    with open_port(path_a) as side:
        accepted = [side.write(bytes(4096)) for _ in range(1000)]  # far beyond any pty buffer
        assert 0 in accepted
        assert side.write_short == 4096 * 1000 - sum(accepted) > 0


def test_end_of_stream_and_closed_transports_are_named_errors() -> None:
    r, w = os.pipe()
    os.close(w)
    with FdTransport(r, "pipe") as t, pytest.raises(TransportError, match="pipe: read failed: end of stream"):
        t.read()
    a, b = loopback_pair(names=("la", "lb"))
    a.close()
    with pytest.raises(TransportError, match="la: write on a closed transport"):
        a.write(b"x")
    with pytest.raises(TransportError, match="lb: write failed: the other end is closed"):
        b.write(b"x")
    with pytest.raises(TransportError, match=r"lb: read: expected max_bytes >= 1, got 0"):
        b.read(0)


def test_loopback_pair_is_bounded_and_non_blocking() -> None:
    a, b = loopback_pair(capacity=10)
    assert a.write(bytes(range(15))) == 10 and a.write_short == 5
    assert b.read(4) == bytes(range(4))
    assert b.read() == bytes(range(4, 10))
    assert b.read() == b""
    assert b.write(b"hi") == 2 and a.read() == b"hi"


# ---- the relay, deterministic ------------------------------------------------------------------
def dues(cfg: LineConfig, n: int, t0: int = 0) -> list[int]:
    return [t0 + cfg.transmit_ns(i + 1) + cfg.latency_ns for i in range(n)]


def feed(relay: Relay, n: int, t: int) -> None:
    """Step at time t until n bytes from side A are inside the a->b line (ptys deliver lazily)."""
    fd = relay.a.fileno()
    assert fd is not None
    while relay.link.a_to_b.bytes_written < n:
        ready, _, _ = select.select([fd], [], [], TIMEOUT_S)
        assert ready, f"expected {n} bytes from A, got {relay.link.a_to_b.bytes_written}"
        relay.step(t)


def test_the_relay_over_ptys_delivers_each_byte_exactly_when_due(relay_clock: FakeClock) -> None:
    cfg = LineConfig(baud=115200, latency_ns=1_000_000)
    relay = Relay.over_pty(cfg, clock=relay_clock)
    assert relay.pty is not None and relay.epoch_ns == 0
    try:
        with open_port(relay.pty.path_a) as side_a, open_port(relay.pty.path_b) as side_b:
            payload = bytes(range(200, 256)) + b"\r\n\x00"
            assert side_a.write(payload) == len(payload)
            feed(relay, len(payload), 0)
            line = relay.link.a_to_b
            for i, due in enumerate(dues(cfg, len(payload))):
                relay.step(due - 1)
                assert line.bytes_delivered == relay.b.bytes_out == i
                relay.step(due)
                assert line.bytes_delivered == relay.b.bytes_out == i + 1
            assert read_exactly(side_b, len(payload)) == payload
            assert side_b.read() == b""
            # And back the other way, queued from a later (emulated) time.
            t1 = 10**9
            assert side_b.write(b"ack") == 3
            fd_b = relay.b.fileno()
            assert fd_b is not None
            wait_readable_count(fd_b, 3)
            relay.step(t1)
            relay.step(t1 + cfg.transmit_ns(3) + cfg.latency_ns)
            assert read_exactly(side_a, 3) == b"ack"
            c = relay.counters()
            assert c["a_to_b"]["bytes_delivered"] == len(payload) and c["b_to_a"]["bytes_delivered"] == 3
            assert c["a_to_b"]["rx_overrun"] == c["b_to_a"]["rx_overrun"] == 0
    finally:
        relay.close()


def test_the_relay_applies_the_emulated_bit_errors(relay_clock: FakeClock) -> None:
    cfg = LineConfig(bit_error_rate=0.02, seed=9)
    relay = Relay.over_pty(cfg, clock=relay_clock)
    assert relay.pty is not None
    try:
        with open_port(relay.pty.path_a) as side_a, open_port(relay.pty.path_b) as side_b:
            payload = ALL_BYTES * 2
            side_a.write(payload)
            feed(relay, len(payload), 0)
            relay.step(cfg.transmit_ns(len(payload)))
            got = read_exactly(side_b, len(payload))
    finally:
        relay.close()
    expected_line = EmulatedLine(cfg, label="a->b")  # the relay's a->b line, replayed alone
    expected_line.write(0, payload)
    assert got == expected_line.read(cfg.transmit_ns(len(payload))) != payload
    assert relay.link.a_to_b.bits_flipped == expected_line.bits_flipped > 0


@pytest.mark.parametrize("quantum_bytes", [0, 3])
def test_run_sleeps_exactly_until_the_next_delivery(relay_clock: FakeClock, quantum_bytes: int) -> None:
    cfg = LineConfig(baud=115200)
    quantum = cfg.transmit_ns(quantum_bytes)
    wakes: list[int] = []

    def fake_wait(fds: Sequence[int], timeout_ns: int | None) -> None:
        assert timeout_ns is not None  # there is always a delivery or the end to wait for
        relay_clock.now += timeout_ns
        wakes.append(relay_clock.now)

    relay = Relay.over_pty(cfg, clock=relay_clock, wait=fake_wait, quantum_ns=quantum)
    assert relay.pty is not None
    try:
        with open_port(relay.pty.path_a) as side_a, open_port(relay.pty.path_b) as side_b:
            n = 12
            side_a.write(bytes(range(n)))
            fd_a = relay.a.fileno()
            assert fd_a is not None
            wait_readable_count(fd_a, n)
            due = dues(cfg, n)
            expected, now, delivered = [], 0, 0
            while delivered < n:  # what run() must do: the next due byte, at most once a quantum
                now = max(due[delivered], now + quantum)
                expected.append(now)
                delivered = sum(1 for d in due if d <= now)
            relay.run(until_ns=expected[-1])
            assert read_exactly(side_b, n) == bytes(range(n))
    finally:
        relay.close()
    assert wakes == expected
    assert len(wakes) == n if quantum == 0 else len(wakes) < n  # a quantum batches deliveries
    assert relay.steps == len(expected) + 1  # the pass at 0 that took the input, then one per wake


def test_the_relay_reads_a_side_only_as_far_as_its_line_has_room() -> None:
    """Backpressure, as a real UART gives: a fast sender is held back, never silently dropped."""
    a_app, a_relay = loopback_pair(capacity=1000)
    b_relay, b_app = loopback_pair(capacity=1000)
    cfg = LineConfig(baud=100_000, tx_buffer_bytes=16)  # 100 us per byte
    relay = Relay(a_relay, b_relay, EmulatedLink(cfg), clock=FakeClock(), epoch_ns=0)
    try:
        assert a_app.write(bytes(range(100))) == 100
        relay.step(0)
        line = relay.link.a_to_b
        assert line.bytes_written == 16 and a_relay.bytes_in == 16
        assert relay.next_deadline_ns(0) == 100_000  # the first byte is out: room again
        relay.step(100_000)
        assert line.bytes_written == 17 and b_app.read() == b"\0"
        got = b"\0"
        for k in range(1, 8):  # each late step frees the whole buffer: 16 more each time
            relay.step(k * 10**9)
            got += b_app.read()
        assert got == bytes(range(100))
        assert line.overflow_bytes == 0 and a_app.write_short == 0
    finally:
        relay.close()


def test_bytes_the_receiver_refuses_are_counted_as_rx_overrun() -> None:
    a_app, a_relay = loopback_pair(capacity=1000)
    b_relay, b_app = loopback_pair(capacity=10)
    relay = Relay(a_relay, b_relay, clock=FakeClock(), epoch_ns=0)
    try:
        a_app.write(bytes(25))
        relay.step(0)
        relay.step(10**9)
        c = relay.counters()
        assert c["a_to_b"]["bytes_delivered"] == 25
        assert c["a_to_b"]["rx_overrun"] == 15 and b_app.read() == bytes(10)
    finally:
        relay.close()


def test_stop_wakes_a_sleeping_run_from_another_thread(
        ptys: tuple[str, str, FdTransport, FdTransport]) -> None:
    _, _, master_a, master_b = ptys
    relay = Relay(master_a, master_b)  # the real clock and select: nothing to deliver, sleeps
    thread = threading.Thread(target=relay.run)
    thread.start()
    relay.stop()
    thread.join(TIMEOUT_S)
    assert not thread.is_alive() and relay.stopped
    relay.close()
    relay.stop()  # after close: harmless


def test_relay_rejects_bad_parameters() -> None:
    a, b = loopback_pair()
    with pytest.raises(ValueError, match="expected quantum_ns >= 0"):
        Relay(a, b, quantum_ns=-1)


# ---- python -m protocol.relay ------------------------------------------------------------------
def start_relay(*args: str) -> tuple[subprocess.Popen[bytes], dict[str, object]]:
    proc = subprocess.Popen([sys.executable, "-m", "protocol.relay", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], TIMEOUT_S)
    if not ready:
        proc.kill()
        pytest.fail("the relay printed nothing")
    info = json.loads(proc.stdout.readline())
    return proc, info


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_the_relay_process_prints_two_paths_relays_and_exits_cleanly(sig: signal.Signals) -> None:
    proc, info = start_relay("--baud", "115200", "--latency-ms", "1", "--ber", "0")
    try:
        assert set(info) >= {"a", "b", "baud", "pid"} and info["baud"] == 115200
        path_a, path_b = str(info["a"]), str(info["b"])
        assert path_a != path_b and os.path.exists(path_a) and os.path.exists(path_b)
        with open_port(path_a) as side_a, open_port(path_b) as side_b:
            payload = ALL_BYTES * 3
            assert side_a.write(payload) == len(payload)
            assert read_exactly(side_b, len(payload)) == payload
            assert side_b.write(b"pong") == 4
            assert read_exactly(side_a, 4) == b"pong"
        # A daemon that restarts reopens its path and carries on: the relay holds the slaves.
        with open_port(path_a) as side_a, open_port(path_b) as side_b:
            assert side_a.write(b"again") == 5
            assert read_exactly(side_b, 5) == b"again"
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    closing = json.loads(out.decode().strip().splitlines()[-1])
    assert closing["closed"] is True
    assert closing["counters"]["a_to_b"]["bytes_delivered"] == 768 + 5
    assert closing["counters"]["b_to_a"]["bytes_delivered"] == 4


def test_the_relay_command_refuses_a_bad_option_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--ber", "2"]) == 2
    err = capsys.readouterr().err
    assert "bit_error_rate" in err and "2.0" in err


def test_loopback_loses_nothing_when_another_thread_writes_during_reads() -> None:
    import threading

    from protocol.transport import loopback_pair

    a, b = loopback_pair(capacity=1 << 20)
    payload = bytes(range(256)) * 400

    def writer() -> None:
        for i in range(0, len(payload), 7):
            while a.write(payload[i:i + 7]) == 0:
                pass
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: the race shows at once
    try:
        thread = threading.Thread(target=writer)
        thread.start()
        got = bytearray()
        while thread.is_alive():
            got += b.read(4096)
        thread.join()
        got += b.read(1 << 20)  # what came after the last read in the loop
    finally:
        sys.setswitchinterval(switch)
    assert bytes(got) == payload


# ---- tcp-listen:// ------------------------------------------------------------------------------
def _poll(cond: Any, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.002)


def test_tcp_listen_accepts_a_peer_talks_and_takes_the_next_one_after_it_goes() -> None:
    import socket as so

    from protocol.transport import TcpListenTransport

    t = open_port("tcp-listen://127.0.0.1:0")
    assert isinstance(t, TcpListenTransport)
    port = t.address[1]
    try:
        assert t.write(b"nobody") == 6 and t.dropped_unconnected == 6  # no peer: discarded whole
        assert t.read() == b""
        a = so.create_connection(("127.0.0.1", port))
        a.sendall(b"hello")
        got = bytearray()
        _poll(lambda: got.extend(t.read()) or bytes(got) == b"hello")
        assert t.connected and t.accepted == 1 and t.fileno() != t._listen.fileno()
        assert t.write(b"back") == 4
        assert a.recv(16) == b"back"
        b = so.create_connection(("127.0.0.1", port))  # a second peer meanwhile: refused
        _poll(lambda: t.read() == b"" and t.refused == 1)
        assert b.recv(16) == b""
        b.close()
        a.close()  # the peer goes ...
        _poll(lambda: t.read() == b"" and not t.connected)
        assert t.disconnects == 1 and "peer gone" in t.notes[-1]
        c = so.create_connection(("127.0.0.1", port))  # ... and the next one is taken
        c.sendall(b"again")
        got.clear()
        _poll(lambda: got.extend(t.read()) or bytes(got) == b"again")
        assert t.accepted == 2 and t.counters()["refused"] == 1
        c.close()
    finally:
        t.close()


def test_tcp_listen_takes_a_waiting_successor_when_the_peer_left_unread() -> None:
    """The peer closes and its successor connects before the listener has read the close (a
    restarted HLC on a loaded machine): the successor is taken, not refused."""
    import socket as so

    t = open_port("tcp-listen://127.0.0.1:0")
    port = t.address[1]  # type: ignore[attr-defined]
    try:
        a = so.create_connection(("127.0.0.1", port))
        _poll(lambda: t.read() == b"" and t.connected)
        a.close()  # gone, and not read since
        b = so.create_connection(("127.0.0.1", port))
        b.sendall(b"hello")
        got = bytearray()
        _poll(lambda: got.extend(t.read()) or bytes(got) == b"hello")
        assert t.accepted == 2 and t.counters()["refused"] == 0 and t.disconnects == 1
        assert t.write(b"back") == 4 and b.recv(16) == b"back"
        b.close()
    finally:
        t.close()


def test_tcp_listen_refuses_a_bad_url_and_a_taken_port() -> None:
    with pytest.raises(TransportError, match="HOST:PORT"):
        open_port("tcp-listen://localhost")
    t = open_port("tcp-listen://127.0.0.1:0")
    try:
        port = t.address[1]  # type: ignore[attr-defined]
        with pytest.raises(TransportError, match="cannot listen"):
            open_port(f"tcp-listen://127.0.0.1:{port}")
    finally:
        t.close()


def test_tcp_dial_redials_when_the_link_goes_and_discards_writes_meanwhile() -> None:
    import socket as so

    from protocol import transport as tr

    server = so.create_server(("127.0.0.1", 0))
    server.settimeout(5.0)
    port = server.getsockname()[1]
    t = open_port(f"tcp://127.0.0.1:{port}")
    assert isinstance(t, tr.TcpDialTransport)
    try:
        conn, _ = server.accept()
        _poll(lambda: t.write(b"hi") == 2 and t.connected)
        assert conn.recv(16) == b"hi" and t.connects == 1
        conn.sendall(b"there")
        got = bytearray()
        _poll(lambda: got.extend(t.read()) or bytes(got) == b"there")
        conn.close()  # the link is cut
        _poll(lambda: t.read() == b"" and not t.connected)
        assert t.disconnects == 1 and t.fileno() is None
        assert t.write(b"lost") == 4 and t.dropped_unconnected >= 4  # discarded, not queued
        server.setblocking(False)
        accepted: list[so.socket] = []

        def redialled() -> bool:  # it redials by itself, REDIAL_S later, as it is used
            t.read()
            try:
                accepted.append(server.accept()[0])
            except BlockingIOError:
                return False
            return True

        _poll(redialled)
        conn2 = accepted[0]
        conn2.setblocking(True)
        _poll(lambda: t.write(b"again") == 5 and t.connected)
        assert conn2.recv(16).endswith(b"again") and t.connects == 2
        conn2.close()
    finally:
        t.close()
        server.close()


def test_tcp_dial_to_nobody_keeps_trying_and_never_blocks() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: refused
        t = open_port(f"tcp://127.0.0.1:{port}")
        try:
            t0 = time.monotonic()
            for _ in range(100):
                assert t.read() == b"" and t.write(b"x") == 1
            assert time.monotonic() - t0 < 1.0 and not t.connected
        finally:
            t.close()
    with pytest.raises(TransportError, match="tcp://HOST:PORT"):
        open_port("tcp://nohost")
