"""Serve a run's records live to the Foxglove app, and log to a file and the live view at once.

`LiveSink` is a `LogSink` (mcaplog.handoff) that publishes each record on a channel of a
foxglove-sdk WebSocket server instead of writing it to a file: same topic names, schema names,
schema encodings and schema data as the MCAP files (`Topic.schema_data()`), messages in CDR or
JSON exactly as encoded for the file, log time passed through. Foxglove connects to
ws://localhost:8765 and a layout made for the files (deploy/foxglove/) works unchanged.

One server per process: the llc, hlc and sim sinks of a simulation all live in one process and
must share one port, so sinks get theirs from `live_server()` (or are handed a `LiveServer`).

`TeeSink` puts every record to several sinks: the file sink first, then the live one.

foxglove-sdk is optional (`pip install 'robot3[live]'`); it is imported when a server is
started, never at import time, so the rest of the package works without it.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from mcaplog.errors import LogError
from mcaplog.handoff import LogSink
from mcaplog.topics import Process, Topic, topics_of

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"  # never 0.0.0.0: the view has no authentication
INSTALL_HINT = "pip install 'robot3[live]'"
_R = TypeVar("_R")


class LiveError(LogError):
    """The live view could not be started."""


class LiveUnavailableError(LiveError):
    """foxglove-sdk is not installed."""


def _sdk() -> Any:
    # Through importlib so that mypy sees Any whether or not the optional package is installed
    # (a plain import would need an ignore that is "unused" on machines that have it).
    try:
        return importlib.import_module("foxglove")
    except ImportError as exc:
        raise LiveUnavailableError(f"the live view needs foxglove-sdk: {INSTALL_HINT} ({exc})") from exc


class LiveServer:
    """A foxglove-sdk WebSocket server with its own SDK context, and one channel per topic.

    The private context keeps our channels apart from anything else in the process that logs
    to the SDK's global context (and lets tests run several servers side by side)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str = "robot3") -> None:
        fg = _sdk()
        self._fg = fg
        self.host = host
        self.requested_port = port
        self.context: Any = fg.Context()
        try:
            self._server: Any = fg.start_server(name=name, host=host, port=port, context=self.context)
        except (RuntimeError, ValueError, OSError) as exc:
            raise LiveError(f"cannot serve the live view on {host}:{port}: {exc}") from exc
        self.port: int = int(self._server.port)
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()  # sinks of different threads may create channels at once
        self.stopped = False

    @property
    def url(self) -> str:
        return f"ws://{'localhost' if self.host in ('127.0.0.1', '::1') else self.host}:{self.port}"

    def channel(self, topic: Topic) -> Any:
        """The channel of `topic`, created (advertised) on first use and shared afterwards."""
        with self._lock:
            found = self._channels.get(topic.name)
            if found is None:
                schema = self._fg.Schema(name=topic.schema_name, encoding=topic.schema_encoding,
                                         data=topic.schema_data())
                found = self._fg.Channel(topic.name, schema=schema, message_encoding=topic.message_encoding,
                                         context=self.context)
                self._channels[topic.name] = found
            return found

    def channels(self) -> dict[str, Any]:
        with self._lock:
            return dict(self._channels)

    def stop(self) -> None:
        if self.stopped:
            return
        self.stopped = True
        self._server.stop()


_shared: LiveServer | None = None
_shared_lock = threading.Lock()


def live_server(port: int = DEFAULT_PORT, host: str = DEFAULT_HOST) -> LiveServer:
    """This process's server, started on the first call. Later calls must ask for the same
    address (or for port 0, "any", once one is running): two ports in one process would split
    the run across two Foxglove connections."""
    global _shared
    with _shared_lock:
        if _shared is not None and not _shared.stopped:
            same = _shared.host == host and port in (0, _shared.requested_port, _shared.port)
            if not same:
                raise LiveError(f"the live view already runs on {_shared.host}:{_shared.port}, "
                                f"not {host}:{port}")
            return _shared
        _shared = LiveServer(port, host)
        return _shared


def stop_live_server() -> None:
    """Stop this process's shared server, if any (the next `live_server()` starts a new one)."""
    global _shared
    with _shared_lock:
        if _shared is not None:
            _shared.stop()
            _shared = None


class LiveSink:
    """A `LogSink` that publishes to the live view. `put` hands the bytes to the SDK, which
    queues them per connected client and drops the oldest when a client is slow, so it never
    waits; anything the SDK refuses is counted in `dropped`, never raised into the producer.

    `topics`: a process name (its catalog topics) or the topics themselves; every one is
    advertised at once, so Foxglove lists them before the first message arrives."""

    def __init__(self, topics: Process | Iterable[Topic], *, server: LiveServer | None = None,
                 port: int = DEFAULT_PORT, host: str = DEFAULT_HOST) -> None:
        chosen = topics_of(topics) if isinstance(topics, str) else tuple(topics)
        self.server = server if server is not None else live_server(port, host)
        self._channels: dict[str, Any] = {t.name: self.server.channel(t) for t in chosen}
        self.dropped = 0
        self.records = 0
        self.metadata: dict[str, dict[str, str]] = {}
        self._closed = False

    def put(self, topic: str, log_time_ns: int, payload: bytes) -> bool:
        channel = self._channels.get(topic)
        if channel is None:
            # A topic this sink was not made for is a programming error, as in PipeSink, not
            # something the producer should silently lose.
            raise LogError(f"live sink has no topic {topic!r}")
        if self._closed:
            self.dropped += 1
            return False
        try:
            channel.log(bytes(payload), log_time=log_time_ns)
        except Exception:  # the SDK's errors are not ours to raise into the control loop
            self.dropped += 1
            return False
        self.records += 1
        return True

    def pump(self) -> None:
        pass  # the SDK sends from its own threads

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        # The WebSocket protocol has no run metadata; kept so a caller can show it otherwise.
        self.metadata[name] = dict(values)

    def end(self) -> None:
        """Stop publishing: later records are dropped (counted), as nothing waits on a view."""
        self._closed = True

    def close(self) -> int:
        """`end`. The shared server keeps running (other sinks may use it) until
        `stop_live_server()` or process exit."""
        self.end()
        return 0


class TeeSink:
    """One `LogSink` over several: every record goes to each, in order (put the file first).
    `put` is True when every sink took the record; `dropped` and `records` are the sums."""

    def __init__(self, *sinks: LogSink) -> None:
        if not sinks:
            raise LogError("TeeSink needs at least one sink")
        self.sinks: tuple[LogSink, ...] = sinks

    # Properties with setters, because LogSink declares plain (settable) attributes.
    @property
    def dropped(self) -> int:
        return sum(s.dropped for s in self.sinks)

    @dropped.setter
    def dropped(self, value: int) -> None:
        raise AttributeError("TeeSink.dropped is the sum of its sinks' counts")

    @property
    def records(self) -> int:
        return sum(s.records for s in self.sinks)

    @records.setter
    def records(self, value: int) -> None:
        raise AttributeError("TeeSink.records is the sum of its sinks' counts")

    def put(self, topic: str, log_time_ns: int, payload: bytes) -> bool:
        ok = True
        for sink in self.sinks:
            ok = sink.put(topic, log_time_ns, payload) and ok
        return ok

    def pump(self) -> None:
        for sink in self.sinks:
            sink.pump()

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        for sink in self.sinks:
            sink.add_metadata(name, values)

    def end(self) -> None:
        """`end` every sink, even when one fails; the first error re-raised after all."""
        self._each(lambda sink: sink.end())

    def close(self) -> int:
        """Close every sink, even when one fails (the file must be finalised whatever the live
        view does); the first non-zero status, and the first error re-raised after all."""
        return next((code for code in self._each(lambda sink: sink.close()) if code), 0)

    def _each(self, act: Callable[[LogSink], _R]) -> list[_R]:
        results: list[_R] = []
        error: Exception | None = None
        for sink in self.sinks:
            try:
                results.append(act(sink))
            except Exception as exc:
                error = error or exc
        if error is not None:
            raise error
        return results


__all__ = ["DEFAULT_PORT", "LiveError", "LiveServer", "LiveSink", "LiveUnavailableError",
           "TeeSink", "live_server", "stop_live_server"]
