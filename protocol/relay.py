"""The link emulator between two real processes: a relay over two transports (usually ptys).

Bytes read from side A are written into the emulated a->b line at the time they are read and
written to side B when the line delivers them, so they arrive at B at the configured baud rate
with the configured latency, bit errors, drops and cuts; the same for B -> A. The relay is a
thin shell over `protocol.emulator`: it owns no timing rules of its own.

Two choices that keep it faithful to a real serial port:

- Backpressure, not loss, when a sender outruns the line: the relay reads a side only as far
  as that line's transmit buffer has room, so a daemon flooding the link sees short writes
  (as on a real UART) instead of silently lost bytes. The pty's own buffer adds to the
  emulated `tx_buffer_bytes`; the lockstep simulator, which writes to the line directly, sees
  exactly `tx_buffer_bytes`.
- A receiver that does not read loses bytes, as a UART's receive FIFO overruns: bytes the
  destination refuses are counted in `rx_overrun` and dropped.

The clock and the wait are injectable: `step(now_ns)` is one deterministic pass and `run()`
sleeps (select) until the next delivery or input. `quantum_ns` bounds how often deliveries wake
the relay (a real UART hands bytes over in FIFO bursts too); 0 wakes for every byte.

    python -m protocol.relay --baud 115200 [--ber 1e-3] [--latency-ms 1]

creates a pty pair, prints {"a": path, "b": path, ...} as one JSON line on stdout, relays until
SIGINT/SIGTERM, then prints the counters as a second JSON line and exits 0.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import signal
import sys
import time
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any

from protocol.emulator import EmulatedLine, EmulatedLink, LineConfig, LinkConfigError
from protocol.transport import PtyPair, Transport, TransportError, pty_pair

Clock = Callable[[], int]
WaitFn = Callable[[Sequence[int], int | None], object]  # (readable fds, timeout ns or None)


def select_wait(fds: Sequence[int], timeout_ns: int | None) -> object:
    """The default wait: until one of `fds` is readable or the timeout passes."""
    return select.select(list(fds), [], [], None if timeout_ns is None else timeout_ns / 1e9)


class _Direction:
    """One way through the relay: source transport -> emulated line -> destination transport."""

    __slots__ = ("dst", "line", "rx_overrun", "src")

    def __init__(self, src: Transport, line: EmulatedLine, dst: Transport) -> None:
        self.src, self.line, self.dst = src, line, dst
        self.rx_overrun = 0


class Relay:
    """Forwards A <-> B through an `EmulatedLink` on a real (or injected) clock."""

    def __init__(self, a: Transport, b: Transport, link: EmulatedLink | None = None, *,
                 clock: Clock = time.monotonic_ns, wait: WaitFn = select_wait,
                 epoch_ns: int | None = None, quantum_ns: int = 0, poll_ns: int = 1_000_000,
                 read_chunk: int = 4096) -> None:
        if quantum_ns < 0 or poll_ns <= 0 or read_chunk < 1:
            raise ValueError(
                f"Relay: expected quantum_ns >= 0, poll_ns > 0, read_chunk >= 1; "
                f"got {quantum_ns}, {poll_ns}, {read_chunk}"
            )
        self.a, self.b = a, b
        self.link = link if link is not None else EmulatedLink()
        self._clock = clock
        self._wait = wait
        # Line time is relative to the relay's start, so configured cuts mean "ms after start".
        self.epoch_ns = clock() if epoch_ns is None else epoch_ns
        self.quantum_ns = quantum_ns
        self.poll_ns = poll_ns
        self.read_chunk = read_chunk
        self._dirs = (_Direction(a, self.link.a_to_b, b), _Direction(b, self.link.b_to_a, a))
        # The self-pipe makes stop() wake a sleeping select, from another thread or a signal.
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._stopped = False
        self._closed = False
        self._last_step_ns: int | None = None
        self.steps = 0
        self.pty: PtyPair | None = None

    @classmethod
    def over_pty(cls, config: LineConfig | None = None, config_ba: LineConfig | None = None,
                 **kwargs: Any) -> Relay:
        """A relay between the masters of a fresh `pty_pair()`; `relay.pty.paths` for the daemons."""
        pair = pty_pair()
        try:
            a, b = pair.transports()
            relay = cls(a, b, EmulatedLink(config, config_ba), **kwargs)
        except BaseException:
            pair.close()
            raise
        relay.pty = pair
        return relay

    # -- the deterministic pass ----------------------------------------------------------------

    def step(self, now_ns: int) -> int:
        """One pass at clock time `now_ns`: take input into the lines, hand over what is due.

        Returns the number of bytes handed to the destinations.
        """
        t = now_ns - self.epoch_ns
        delivered = 0
        for d in self._dirs:
            free = d.line.free_bytes(t)
            if free > 0:
                data = d.src.read(min(free, self.read_chunk))
                if data:
                    d.line.write(t, data)
            out = d.line.read(t)
            if out:
                n = d.dst.write(out)
                d.rx_overrun += len(out) - n
                delivered += n
        self.steps += 1
        self._last_step_ns = now_ns
        return delivered

    def next_deadline_ns(self, now_ns: int) -> int | None:
        """Clock time of the next thing the relay must do without input (None: only input)."""
        t = now_ns - self.epoch_ns
        times: list[int] = []
        for d in self._dirs:
            due = d.line.next_delivery_ns()
            if due is not None:
                times.append(max(due, t + self.quantum_ns) if self.quantum_ns else due)
            if d.line.free_bytes(t) == 0:
                # A full line: resume reading its source when the byte on the wire is out.
                end = d.line.next_transmit_end_ns(t)
                if end is not None:
                    times.append(end)
            elif d.src.fileno() is None:
                times.append(t + self.poll_ns)  # nothing to select on: poll
        return min(times) + self.epoch_ns if times else None

    # -- the loop --------------------------------------------------------------------------------

    def run(self, until_ns: int | None = None) -> None:
        """Relay until `stop()`, or until a pass at clock time >= `until_ns` (that pass included).

        Sleeps in the injected wait between passes.
        """
        while not self._stopped:
            now = self._clock()
            self.step(now)
            if until_ns is not None and now >= until_ns:
                break
            deadline = self.next_deadline_ns(now)
            if until_ns is not None:
                deadline = until_ns if deadline is None else min(deadline, until_ns)
            fds = [self._wake_r]
            for d in self._dirs:
                fd = d.src.fileno()
                if fd is not None and d.line.free_bytes(now - self.epoch_ns) > 0:
                    fds.append(fd)
            self._wait(fds, None if deadline is None else max(0, deadline - now))

    def cut_now(self, duration_ns: int) -> None:
        """The line carries nothing for `duration_ns` from now (both directions). Safe from a
        signal handler: it only replaces the lines' tuple of cut windows."""
        now = self._clock() - self.epoch_ns
        self.link.add_cut(max(0, now), max(0, now) + duration_ns)

    def stop(self) -> None:
        """Make `run()` return at its next pass. Safe from a signal handler or another thread."""
        self._stopped = True
        if self._closed:
            return  # the pipe's fd numbers may already belong to someone else
        with contextlib.suppress(BlockingIOError):  # full: a wake-up is already pending
            os.write(self._wake_w, b"\0")

    @property
    def stopped(self) -> bool:
        return self._stopped

    def close(self) -> None:
        """Close both transports, the pty pair if the relay created it, and the wake pipe."""
        if self._closed:
            return
        self._closed = True
        self._stopped = True
        self.a.close()
        self.b.close()
        if self.pty is not None:
            self.pty.close()
        os.close(self._wake_r)
        os.close(self._wake_w)

    def counters(self) -> dict[str, Any]:
        out: dict[str, Any] = {"steps": self.steps}
        for key, d in zip(("a_to_b", "b_to_a"), self._dirs, strict=True):
            out[key] = {**d.line.counters(), "rx_overrun": d.rx_overrun}
        out["a"] = self.a.counters()
        out["b"] = self.b.counters()
        return out


# -- python -m protocol.relay -----------------------------------------------------------------


def _cut(text: str) -> tuple[int, int]:
    try:
        start, end = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START_MS:END_MS, got {text!r}") from None
    return round(start * 1e6), round(end * 1e6)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m protocol.relay",
        description="Create a pty pair and relay between them through the emulated serial link.",
    )
    p.add_argument("--baud", type=int, default=115200, help="line speed, 8N1 (default 115200)")
    p.add_argument("--ber", type=float, default=0.0, help="bit error rate per data bit (default 0)")
    p.add_argument("--drop-rate", type=float, default=0.0, help="probability a byte is lost (default 0)")
    p.add_argument("--latency-ms", type=float, default=0.0, help="extra propagation delay (default 0)")
    p.add_argument("--cut", type=_cut, action="append", default=[], metavar="START_MS:END_MS",
                   help="the line carries nothing in this window after start (repeatable)")
    p.add_argument("--cut-on-signal", type=float, default=None, metavar="MS",
                   help="on each SIGUSR1, the line carries nothing for MS from then (a cable pulled "
                        "when the caller chooses, e.g. once a session is up)")
    p.add_argument("--tx-buffer-bytes", type=int, default=4096, help="sender buffer per direction")
    p.add_argument("--seed", type=int, default=0, help="seed of the error streams (default 0)")
    p.add_argument("--quantum-us", type=float, default=500.0,
                   help="deliver at most once per this many µs, in bursts like a UART FIFO (default 500)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        config = LineConfig(baud=args.baud, latency_ns=round(args.latency_ms * 1e6),
                            bit_error_rate=args.ber, drop_rate=args.drop_rate, cuts=tuple(args.cut),
                            tx_buffer_bytes=args.tx_buffer_bytes, seed=args.seed)
        if args.quantum_us < 0:
            raise ValueError(f"--quantum-us: expected >= 0, got {args.quantum_us}")
        if args.cut_on_signal is not None and not 0 < args.cut_on_signal <= 3_600_000:
            raise ValueError(f"--cut-on-signal: expected 0 < MS <= 3600000, got {args.cut_on_signal}")
    except (LinkConfigError, ValueError) as exc:
        print(f"relay: {exc}", file=sys.stderr)
        return 2
    try:
        relay = Relay.over_pty(config, quantum_ns=round(args.quantum_us * 1e3))
    except TransportError as exc:
        print(f"relay: {exc}", file=sys.stderr)
        return 1

    def on_signal(signum: int, frame: FrameType | None) -> None:
        relay.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.cut_on_signal is not None:
        cut_ns = round(args.cut_on_signal * 1e6)
        signal.signal(signal.SIGUSR1, lambda signum, frame: relay.cut_now(cut_ns))
    assert relay.pty is not None
    status = 0
    try:
        print(json.dumps({"a": relay.pty.path_a, "b": relay.pty.path_b, "baud": config.baud,
                          "pid": os.getpid()}), flush=True)
        relay.run()
    except TransportError as exc:
        print(f"relay: {exc}", file=sys.stderr)
        status = 1
    finally:
        counters = relay.counters()
        relay.close()
    # Whoever started us may have stopped listening; the counters are a courtesy.
    with contextlib.suppress(BrokenPipeError):
        print(json.dumps({"closed": True, "counters": counters}), flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
