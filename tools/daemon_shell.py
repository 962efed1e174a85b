"""What the `robot3 llc` and `robot3 hlc` shells share: their arguments' checks and the
signals that stop them. Its own module so that the HLC does not import the LLC's daemon, HAL and
real-time set-up with them (0.2-0.4 s of every HLC start-up)."""

from __future__ import annotations

import importlib.util
import math
import pkgutil
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

from tools.errors import UsageError


def check_duration(duration: float | None) -> float | None:
    if duration is not None and not (math.isfinite(duration) and 0 < duration <= 7 * 24 * 3600):
        raise UsageError(f"--duration {duration}: must be > 0 s and at most a week")
    return duration


def check_port_url(url: str) -> None:
    """A URL whose scheme pyserial has no handler for is a usage error (exit 2); whether a
    device or host can be opened is only known by trying (exit 1 when it cannot)."""
    if "://" not in url:
        return
    scheme = url.split("://", 1)[0].lower()
    if scheme in ("tcp-listen", "tcp"):  # ours (protocol.transport), not pyserial's
        return
    try:
        found = scheme.isidentifier() and importlib.util.find_spec(
            f"serial.urlhandler.protocol_{scheme}") is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        import serial.urlhandler

        handlers = pkgutil.iter_modules(serial.urlhandler.__path__)
        known = sorted(m.name.removeprefix("protocol_") for m in handlers)
        raise UsageError(f"--port {url}: unknown URL scheme {scheme!r} (pyserial knows {', '.join(known)}; "
                         "or give a device path)")


@contextmanager
def stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """SIGINT and SIGTERM call `stop` (again and again: a daemon's stop is idempotent)."""
    def handler(signum: int, frame: FrameType | None) -> None:
        stop()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
