"""systemd's notify protocol for the daemons: READY, STATUS, WATCHDOG, STOPPING (sd_notify(3)).

A unit with `Type=notify` starts a daemon with `$NOTIFY_SOCKET` (an AF_UNIX datagram socket; a
leading '@' is Linux's abstract namespace) and, with `WatchdogSec=`, `$WATCHDOG_USEC` (and
`$WATCHDOG_PID`, the process it is meant for). The daemon sends newline-separated `KEY=VALUE`
datagrams: `READY=1` once it is doing its job, `WATCHDOG=1` at least every WATCHDOG_USEC (every
half of it, as sd_watchdog_enabled(3) advises), `STATUS=...` for `systemctl status`, and
`STOPPING=1` as it begins to stop. No libsystemd: the protocol is one sendto.

Never in the tick: the LLC's link thread and the HLC's loop call `LivenessPinger.poll` once per
pass; a send is one non-blocking datagram (MSG_DONTWAIT), and a failure is counted, never
raised (a daemon must not stop because its supervisor went away). Without `$NOTIFY_SOCKET`
everything here is a no-op.

Liveness, not just life: `LivenessPinger` sends WATCHDOG=1 only when its `progress()` count
moved since the last ping (the LLC: ticks run; the HLC: periods stepped), so a wedged tick
thread or loop stops the pings, and systemd's WatchdogSec kills and restarts the daemon (the
LLC's HAL then de-energizes what it can: docs/HARDWARE.md says which backends can promise it).
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Mapping


class SystemdNotifier:
    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        path = env.get("NOTIFY_SOCKET", "")
        self.address: str | None = None
        if path.startswith("@"):
            self.address = "\0" + path[1:]
        elif path.startswith("/"):
            self.address = path
        self.watchdog_usec = 0
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_usec = int(usec)
        self.sent = 0
        self.failed = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to ping: half of WATCHDOG_USEC; None without a watchdog."""
        return self.watchdog_usec / 2e6 if self.watchdog_usec and self.enabled else None

    def notify(self, *fields: str) -> bool:
        """Send one datagram of `fields` ("KEY=VALUE"); False (counted) if it could not go."""
        if self._sock is None or self.address is None:
            return False
        data = "\n".join(f.replace("\n", " ") for f in fields).encode()
        try:
            self._sock.sendto(data, socket.MSG_DONTWAIT, self.address)
        except OSError as exc:
            self.failed += 1
            self.last_error = str(exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []), f"MAINPID={os.getpid()}")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def summary(self) -> dict[str, object]:
        return {"enabled": self.address is not None, "watchdog_usec": self.watchdog_usec, "sent": self.sent,
                "failed": self.failed, **({"last_error": self.last_error} if self.last_error else {})}


class LivenessPinger:
    """WATCHDOG=1 every `notifier.watchdog_interval_s`, but only while `progress()` moves."""

    def __init__(self, notifier: SystemdNotifier, progress: Callable[[], int],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.notifier = notifier
        self.progress = progress
        self.clock = clock
        self.interval = notifier.watchdog_interval_s
        self._next = clock()
        self._last: int | None = None
        self.pings = 0
        self.withheld = 0  # intervals in which progress stood still: no ping

    def poll(self) -> None:
        if self.interval is None:
            return
        now = self.clock()
        if now < self._next:
            return
        self._next = now + self.interval
        done = self.progress()
        if done == self._last:
            self.withheld += 1
            return
        self._last = done
        if self.notifier.watchdog():
            self.pings += 1
