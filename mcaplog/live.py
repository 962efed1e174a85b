"""Serve a run's records live to the Foxglove app, and log to a file and the live view at once.

`LiveSink` is a `LogSink` (mcaplog.handoff) that publishes each record on a channel of a
foxglove-sdk WebSocket server instead of writing it to a file: same topic names, schema names,
schema encodings and schema data as the MCAP files (`Topic.schema_data()`), messages in CDR or
JSON exactly as encoded for the file, log time passed through. Foxglove connects to
ws://localhost:8765 and a layout made for the files (deploy/foxglove/) works unchanged.

One server per process: the llc, hlc and sim sinks of a simulation all live in one process and
must share one port, so sinks get theirs from `live_server()` (or are handed a `LiveServer`).

`TeeSink` puts every record to several sinks: the file sink first, then the live one.

Clients may also publish to us, when a server is started with `client_topics`: the Foxglove
app's Teleop panel sends velocity commands that way (hlc/teleop/). Only the topics asked for, in
the schemas and encodings asked for, reach their handlers; anything else a client publishes is
counted and dropped (`ClientPublishListener`).

foxglove-sdk is optional (`pip install 'robot3[live]'`); it is imported when a server is
started, never at import time, so the rest of the package works without it.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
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


@dataclass(frozen=True)
class ClientMessage:
    """One message a live-view client published on a channel of a `ClientTopic`."""

    topic: str
    schema_name: str
    encoding: str
    data: bytes
    client_id: int


@dataclass(frozen=True)
class ClientTopic:
    """A topic the live view's clients may publish on. A client channel advertised with this
    topic, one of `schema_names` and one of `encodings` has its messages handed to `handler`,
    on the SDK's thread: it must return at once (decode, hand over; never wait)."""

    topic: str
    schema_names: frozenset[str]
    encodings: tuple[str, ...]
    handler: Callable[[ClientMessage], None]


@dataclass
class ClientPublishCounts:
    channels: int = 0  # client channels accepted (advertised with a ClientTopic's topic and kind)
    channels_ignored: int = 0  # advertised otherwise: another topic, schema or encoding
    messages: int = 0  # handed to a handler
    messages_ignored: int = 0  # on an ignored or unknown channel
    handler_errors: int = 0  # a handler raised (the message is lost, the SDK's thread carries on)


class ClientPublishListener:
    """foxglove-sdk's `ServerListener` for client publishing: keeps which client channels
    belong to which `ClientTopic` (the SDK hands messages over by client and channel id only)
    and passes their messages on. Called on the SDK's threads; never raises into them."""

    def __init__(self, topics: Sequence[ClientTopic]) -> None:
        self.topics: dict[str, ClientTopic] = {t.topic: t for t in topics}
        if len(self.topics) != len(topics):
            raise LiveError("client topics must have distinct names: "
                            f"{', '.join(t.topic for t in topics)}")
        self._lock = threading.Lock()
        self._channels: dict[tuple[int, int], tuple[ClientTopic, str, str]] = {}
        self._counts = ClientPublishCounts()

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        topic = self.topics.get(channel.topic)
        with self._lock:
            if (topic is not None and channel.schema_name in topic.schema_names
                    and channel.encoding in topic.encodings):
                self._channels[(client.id, channel.id)] = (topic, channel.schema_name, channel.encoding)
                self._counts.channels += 1
            else:
                self._counts.channels_ignored += 1

    # A client's subscriptions to our channels: nothing to do here (the SDK serves them), but the
    # SDK calls these on its listener without checking they exist (seen: "Callback failed:
    # AttributeError ... on_unsubscribe" when a subscribed client went away)
    def on_subscribe(self, client: Any, channel: Any) -> None:
        pass

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        pass

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        with self._lock:  # also called for each of a client's channels when it disconnects
            self._channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        with self._lock:
            found = self._channels.get((client.id, client_channel_id))
            if found is None:
                self._counts.messages_ignored += 1
                return
            self._counts.messages += 1
        topic, schema_name, encoding = found
        try:
            topic.handler(ClientMessage(topic.topic, schema_name, encoding, bytes(data), client.id))
        except Exception:  # a handler's bug must not reach the SDK's thread; counted instead
            with self._lock:
                self._counts.handler_errors += 1

    def counts(self) -> ClientPublishCounts:
        """A copy of the counts so far."""
        with self._lock:
            return replace(self._counts)


class LiveServer:
    """A foxglove-sdk WebSocket server with its own SDK context, and one channel per topic.

    The private context keeps our channels apart from anything else in the process that logs
    to the SDK's global context (and lets tests run several servers side by side).

    `client_topics`: the topics clients may publish on (none: the view is read-only). With any,
    the server declares the ClientPublish capability and their encodings, and
    `client_publish` counts what clients sent."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str = "robot3", *,
                 client_topics: Sequence[ClientTopic] = ()) -> None:
        fg = _sdk()
        self._fg = fg
        self.host = host
        self.requested_port = port
        self.context: Any = fg.Context()
        self.client_topics: tuple[ClientTopic, ...] = tuple(client_topics)
        self.client_publish = ClientPublishListener(self.client_topics) if self.client_topics else None
        publishing = self.client_publish is not None
        # the encodings clients may publish in (serverInfo's supportedEncodings)
        encodings = sorted({e for t in self.client_topics for e in t.encodings})
        try:
            self._server: Any = fg.start_server(
                name=name, host=host, port=port, context=self.context,
                capabilities=[fg.Capability.ClientPublish] if publishing else None,
                supported_encodings=encodings if publishing else None,
                server_listener=self.client_publish)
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


def live_server(port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, *,
                client_topics: Sequence[ClientTopic] = ()) -> LiveServer:
    """This process's server, started on the first call. Later calls must ask for the same
    address (or for port 0, "any", once one is running): two ports in one process would split
    the run across two Foxglove connections. `client_topics` (what clients may publish) are
    fixed when the server starts, so the first call must give them; a later call that gives
    others is an error, one that gives none gets the server as it is."""
    global _shared
    with _shared_lock:
        if _shared is not None and not _shared.stopped:
            same = _shared.host == host and port in (0, _shared.requested_port, _shared.port)
            if not same:
                raise LiveError(f"the live view already runs on {_shared.host}:{_shared.port}, "
                                f"not {host}:{port}")
            if client_topics and tuple(client_topics) != _shared.client_topics:
                running = ", ".join(t.topic for t in _shared.client_topics) or "none"
                raise LiveError(f"the live view already runs on {_shared.host}:{_shared.port} "
                                f"accepting client publishing on {running}: start it with "
                                f"{', '.join(t.topic for t in client_topics)} first")
            return _shared
        _shared = LiveServer(port, host, client_topics=client_topics)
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


__all__ = ["DEFAULT_PORT", "ClientMessage", "ClientPublishCounts", "ClientPublishListener", "ClientTopic",
           "LiveError", "LiveServer", "LiveSink", "LiveUnavailableError", "TeeSink", "live_server",
           "stop_live_server"]
