"""The live view (mcaplog.live): TeeSink's fan-out, LiveSink against the real foxglove-sdk server
(with a WebSocket client speaking the Foxglove protocol), and the error when the SDK is missing."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import sys
from typing import Any

import pytest

from mcaplog import live
from mcaplog import topics as T
from mcaplog.errors import LogError
from mcaplog.live import LiveError, LiveServer, LiveSink, LiveUnavailableError, TeeSink


class FakeSink:
    def __init__(self, accept: bool = True, fail_close: bool = False, status: int = 0) -> None:
        self.accept = accept
        self.fail_close = fail_close
        self.status = status
        self.dropped = 0
        self.records = 0
        self.got: list[tuple[str, int, bytes]] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.pumped = 0
        self.ended = False
        self.closed = False

    def put(self, topic: str, log_time_ns: int, payload: bytes) -> bool:
        self.got.append((topic, log_time_ns, payload))
        if self.accept:
            self.records += 1
        else:
            self.dropped += 1
        return self.accept

    def pump(self) -> None:
        self.pumped += 1

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self.metadata[name] = values

    def end(self) -> None:
        self.ended = True

    def close(self) -> int:
        self.closed = True
        if self.fail_close:
            raise LogError("writer died")
        return self.status


# ---- TeeSink ----------------------------------------------------------------------------------

def test_tee_puts_to_every_sink_and_sums_counts() -> None:
    a, b = FakeSink(), FakeSink(accept=False)
    tee = TeeSink(a, b)
    assert tee.put("/sim/body", 5, b"x") is False  # one refused: not every sink has it
    assert a.got == b.got == [("/sim/body", 5, b"x")]  # the refusal did not stop the other
    b.accept = True
    assert tee.put("/sim/body", 6, b"y") is True
    assert (tee.records, tee.dropped) == (3, 1)
    tee.pump()
    tee.add_metadata("robot3.run", {"process": "sim"})
    assert a.pumped == b.pumped == 1
    assert a.metadata == b.metadata == {"robot3.run": {"process": "sim"}}
    with pytest.raises(AttributeError):
        tee.dropped = 0
    tee.end()
    assert a.ended and b.ended
    assert tee.close() == 0
    assert a.closed and b.closed


def test_tee_closes_all_even_when_one_fails() -> None:
    a, b, c = FakeSink(fail_close=True), FakeSink(status=3), FakeSink(status=4)
    with pytest.raises(LogError, match="writer died"):
        TeeSink(a, b, c).close()
    assert a.closed and b.closed and c.closed
    assert TeeSink(FakeSink(), FakeSink(status=3), FakeSink(status=4)).close() == 3


def test_tee_needs_a_sink() -> None:
    with pytest.raises(LogError):
        TeeSink()


# ---- the SDK missing ---------------------------------------------------------------------------

def test_missing_sdk_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # `import foxglove` now raises ImportError
    monkeypatch.setattr(live, "_shared", None)
    for start in (lambda: LiveServer(port=0), lambda: LiveSink("sim", port=0), lambda: live.live_server(0)):
        with pytest.raises(LiveUnavailableError, match=r"pip install 'robot3\[live\]'") as info:
            start()
        assert isinstance(info.value, LogError)


# ---- LiveSink on the real SDK -------------------------------------------------------------------

def _sdk() -> Any:
    return pytest.importorskip("foxglove")


@pytest.fixture
def server() -> Any:
    _sdk()
    srv = LiveServer(port=0)  # any free port
    yield srv
    srv.stop()


def _body(i: int) -> bytes:
    return T.codec(T.BY_NAME["/sim/body"]).encode(
        {"x": 0.01 * i, "y": 0.0, "z": 0.12, "roll": 0.0, "pitch": 0.001 * i, "yaw": 0.0})


def test_channels_carry_the_files_schemas(server: LiveServer) -> None:
    assert server.url == f"ws://localhost:{server.port}"
    sink = LiveSink("sim", server=server)
    LiveSink([T.BY_NAME["/llc/status"], T.BY_NAME["/llc/events"]], server=server)
    channels = server.channels()
    assert set(channels) == {t.name for t in T.topics_of("sim")} | {"/llc/status", "/llc/events"}
    for name, channel in channels.items():
        topic = T.BY_NAME[name]
        schema = channel.schema()
        assert (schema.name, schema.encoding, bytes(schema.data)) == \
            (topic.schema_name, topic.schema_encoding, topic.schema_data())
        assert channel.message_encoding == topic.message_encoding
    for i in range(5):
        assert sink.put("/sim/body", 1_000 + i, _body(i)) is True  # nobody connected: still fine
    assert (sink.records, sink.dropped) == (5, 0)
    # a second sink for the same topics shares the channels rather than advertising twice
    again = LiveSink("sim", server=server)
    assert again._channels["/sim/body"] is channels["/sim/body"]


def test_put_never_raises_what_the_sdk_raises(server: LiveServer) -> None:
    sink = LiveSink("sim", server=server)

    class Broken:
        def log(self, msg: bytes, *, log_time: int | None = None) -> None:
            raise RuntimeError("sdk trouble")

    sink._channels["/sim/body"] = Broken()
    assert sink.put("/sim/body", 1, _body(0)) is False
    assert sink.dropped == 1
    with pytest.raises(LogError):
        sink.put("/llc/joints", 1, b"")  # not this sink's topic: a bug, as in PipeSink
    sink.close()
    assert sink.put("/sim/feet", 2, b"") is False  # after close: dropped, not raised
    assert sink.dropped == 2


def test_busy_port_is_a_live_error(server: LiveServer) -> None:
    with pytest.raises(LiveError, match=str(server.port)):
        LiveServer(port=server.port)


def test_one_shared_server_per_process(monkeypatch: pytest.MonkeyPatch) -> None:
    _sdk()
    monkeypatch.setattr(live, "_shared", None)
    try:
        first = live.live_server(0)
        assert live.live_server(0) is first
        assert live.live_server(first.port) is first
        assert LiveSink("hlc", port=first.port).server is first
        with pytest.raises(LiveError, match="already runs"):
            live.live_server(_free_port())
    finally:
        live.stop_live_server()
    assert live._shared is None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_client_receives_the_records(server: LiveServer) -> None:
    """End to end with a WebSocket client speaking the Foxglove protocol: the advertisement
    carries our schema, and a subscribed client gets our bytes with our log time."""
    websockets = pytest.importorskip("websockets")
    sink = LiveSink("sim", server=server)
    payloads = [_body(i) for i in range(3)]

    async def run() -> tuple[dict[str, Any], list[bytes]]:
        async with websockets.connect(f"ws://127.0.0.1:{server.port}",
                                      subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            advertised: dict[str, Any] = {}
            while "/sim/body" not in advertised:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
                if msg["op"] == "advertise":
                    advertised.update({c["topic"]: c for c in msg["channels"]})
            body = advertised["/sim/body"]
            subscribe = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": body["id"]}]}
            await ws.send(json.dumps(subscribe))
            got: list[bytes] = []
            for _ in range(100):  # the subscription takes effect asynchronously: publish until seen
                sink.put("/sim/body", 123_456_789, payloads[0])
                try:
                    got.append(await asyncio.wait_for(ws.recv(), 0.05))
                    break
                except TimeoutError:
                    continue
            for i, p in enumerate(payloads[1:], 1):
                sink.put("/sim/body", 123_456_789 + i, p)
                while True:  # skipping a late copy of the first, if one was still on its way
                    frame = await asyncio.wait_for(ws.recv(), 5)
                    if struct.unpack_from("<Q", frame, 5)[0] != 123_456_789:
                        break
                got.append(frame)
            return body, got

    body, got = asyncio.run(run())
    topic = T.BY_NAME["/sim/body"]
    assert body["encoding"] == "cdr"
    assert (body["schemaName"], body["schemaEncoding"]) == (topic.schema_name, "ros2msg")
    assert body["schema"] == topic.schema_data().decode()
    assert len(got) == 3
    for i, frame in enumerate(got):
        assert isinstance(frame, bytes)
        opcode, sub_id, log_time = struct.unpack_from("<BIQ", frame)
        assert (opcode, sub_id, log_time) == (1, 7, 123_456_789 + i)  # 1: message data
        assert frame[13:] == payloads[i]
        assert T.decode(topic, frame[13:])["pitch"] == pytest.approx(0.001 * i)


def test_tee_of_file_and_live(tmp_path: Any, server: LiveServer) -> None:
    from mcaplog.handoff import InlineSink
    from mcaplog.writer import RunLogWriter

    file_sink = InlineSink(RunLogWriter(tmp_path, "sim"))
    live_sink = LiveSink("sim", server=server)
    tee = TeeSink(file_sink, live_sink)
    for i in range(4):
        assert tee.put("/sim/body", 1_000_000 * i, _body(i))
    assert (file_sink.records, live_sink.records, tee.records) == (4, 4, 8)
    assert tee.close() == 0
    assert list(tmp_path.glob("*.mcap"))


def test_a_lockstep_run_serves_every_process_live_and_logs_too(tmp_path: Any,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """`robot3 sim --speed max --live --log DIR`: one server for the three processes' topics,
    the files written as without it."""
    _sdk()
    from config import load_config
    from hlc.scenarios import ValveSweepScenario
    from mcaplog.reader import scan_file
    from timeline.lockstep import run_lockstep

    monkeypatch.setattr(live, "_shared", None)
    cfg = load_config()
    try:
        port = _free_port()
        result = run_lockstep(cfg, ValveSweepScenario(cfg), 0.5, consume=lambda f: None,
                              log_dir=tmp_path / "run", live_port=port)
        names = {name for name in live.live_server(port).channels()}
    finally:
        live.stop_live_server()
    assert {"/llc/ticks", "/hlc/commands", "/sim/body"} <= names
    assert all(isinstance(s, TeeSink) for s in result.sinks)
    assert all(s.dropped == 0 and s.records > 0 for s in result.sinks)
    assert scan_file(tmp_path / "run" / "llc.mcap")[0].complete
