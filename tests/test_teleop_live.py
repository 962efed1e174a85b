"""Client publishing on the live view (mcaplog.live's ClientPublishListener, LiveServer's
`client_topics`) and the `/cmd_vel` topic of hlc/teleop: the listener on its own, then the real
foxglove-sdk server driven by a WebSocket client speaking the Foxglove protocol (advertise, then
binary client messages: opcode 0x01, the channel id as uint32 LE, the payload), in JSON and in
CDR, into TeleopInput; and the layout's Teleop panel against all that. (That the robot stops
when the client goes quiet is the velocity command's timeout: tests/test_teleop.py, and on the
wall clock tests/test_teleop_realtime.py.)"""

from __future__ import annotations

import asyncio
import json
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from hlc.command import STOP, VelocityCommand
from hlc.teleop import CMD_VEL_TOPIC, TWIST_SCHEMA_NAMES, TeleopInput, cmd_vel_topic
from mcaplog import live
from mcaplog.live import ClientMessage, ClientPublishListener, ClientTopic, LiveError, LiveServer

LAYOUT = Path(__file__).resolve().parent.parent / "deploy" / "foxglove" / "robot3_layout.json"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


# ---- the listener alone -----------------------------------------------------------------------

def _channel(cid: int, topic: str = "/cmd_vel", encoding: str = "json",
             schema_name: str = "geometry_msgs/msg/Twist") -> Any:
    return SimpleNamespace(id=cid, topic=topic, encoding=encoding, schema_name=schema_name)


def test_the_listener_hands_over_only_accepted_channels() -> None:
    got: list[ClientMessage] = []
    cmd_vel = ClientTopic("/cmd_vel", TWIST_SCHEMA_NAMES, ("json", "cdr"), got.append)
    listener = ClientPublishListener([cmd_vel])
    alice, bob = SimpleNamespace(id=1), SimpleNamespace(id=2)
    listener.on_client_advertise(alice, _channel(1))
    listener.on_client_advertise(alice, _channel(2, encoding="cdr", schema_name="geometry_msgs/Twist"))
    listener.on_client_advertise(alice, _channel(3, topic="/other"))
    listener.on_client_advertise(alice, _channel(4, schema_name="geometry_msgs/msg/TwistStamped"))
    listener.on_client_advertise(alice, _channel(5, encoding="ros1"))
    listener.on_client_advertise(bob, _channel(1, topic="/other"))  # bob's channel 1 is not alice's
    for client, cid in ((alice, 1), (alice, 2), (alice, 3), (alice, 4), (alice, 5), (bob, 1), (alice, 99)):
        listener.on_message_data(client, cid, b"m%d" % cid)
    assert [(m.client_id, m.encoding, m.schema_name, m.data) for m in got] == [
        (1, "json", "geometry_msgs/msg/Twist", b"m1"), (1, "cdr", "geometry_msgs/Twist", b"m2")]
    assert all(m.topic == "/cmd_vel" for m in got)
    counts = listener.counts()
    assert (counts.channels, counts.channels_ignored) == (2, 4)
    assert (counts.messages, counts.messages_ignored) == (2, 5)
    listener.on_client_unadvertise(alice, 1)
    listener.on_message_data(alice, 1, b"late")
    assert len(got) == 2 and listener.counts().messages_ignored == 6


def test_a_handler_that_raises_is_counted_not_raised() -> None:
    def broken(message: ClientMessage) -> None:
        raise RuntimeError("bug")

    listener = ClientPublishListener([ClientTopic("/cmd_vel", TWIST_SCHEMA_NAMES, ("json",), broken)])
    client = SimpleNamespace(id=7)
    listener.on_client_advertise(client, _channel(1))
    listener.on_message_data(client, 1, b"{}")
    assert listener.counts().handler_errors == 1


def test_client_topics_are_distinct() -> None:
    topic = ClientTopic("/cmd_vel", TWIST_SCHEMA_NAMES, ("json",), lambda m: None)
    with pytest.raises(LiveError, match="distinct"):
        ClientPublishListener([topic, topic])


def test_the_cmd_vel_handler_decodes_offers_and_counts() -> None:
    teleop = TeleopInput()
    topic = cmd_vel_topic(teleop, clock=lambda: 42.0)
    assert (topic.topic, set(topic.encodings)) == ("/cmd_vel", {"json", "cdr"})
    assert topic.schema_names == {"geometry_msgs/msg/Twist", "geometry_msgs/Twist"}
    topic.handler(ClientMessage("/cmd_vel", "geometry_msgs/Twist", "json", b'{"linear": {"x": 0.05}}', 1))
    topic.handler(ClientMessage("/cmd_vel", "geometry_msgs/Twist", "json", b"{", 1))
    latest, counts = teleop.latest(), teleop.counters()
    assert latest is not None and (latest.command, latest.source, latest.t_s) == (
        VelocityCommand(0.05, 0.0, 0.0), "live", 42.0)
    assert (counts.accepted, counts.bad_messages) == (1, 1)
    assert counts.last_problem.startswith("live: Twist is not JSON")


# ---- the real server -----------------------------------------------------------------------------

@pytest.fixture
def teleop_server() -> Iterator[tuple[TeleopInput, LiveServer]]:
    pytest.importorskip("foxglove")
    pytest.importorskip("websockets")
    teleop = TeleopInput()
    server = LiveServer(port=0, client_topics=[cmd_vel_topic(teleop)])
    yield teleop, server
    server.stop()


def _cdr(vx: float, vy: float, yaw: float) -> bytes:
    return b"\x00\x01\x00\x00" + struct.pack("<6d", vx, vy, 0.0, 0.0, 0.0, yaw)


def _json(vx: float, vy: float, yaw: float) -> bytes:
    return json.dumps({"linear": {"x": vx, "y": vy, "z": 0}, "angular": {"x": 0, "y": 0, "z": yaw}}).encode()


def _frame(channel_id: int, payload: bytes) -> bytes:
    return struct.pack("<BI", 0x01, channel_id) + payload  # client message data


async def _wait_until(check: Any, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < end, "timed out waiting for the server"
        await asyncio.sleep(0.01)


@pytest.mark.parametrize(("encoding", "schema_name", "encode"), [
    ("json", "geometry_msgs/msg/Twist", _json),
    ("cdr", "geometry_msgs/msg/Twist", _cdr),
    ("json", "geometry_msgs/Twist", _json),  # the ROS 1 name Foxglove's panel uses
])
def test_a_client_drives_teleop(teleop_server: tuple[TeleopInput, LiveServer], encoding: str,
                                schema_name: str, encode: Any) -> None:
    import websockets

    teleop, server = teleop_server
    now = time.monotonic

    def newest() -> VelocityCommand | None:
        latest = teleop.latest()
        return None if latest is None else latest.command

    async def run() -> dict[str, Any]:
        async with websockets.connect(f"ws://127.0.0.1:{server.port}", subprotocols=SUBPROTOCOLS) as ws:
            info = json.loads(await asyncio.wait_for(ws.recv(), 5))
            await ws.send(json.dumps({"op": "advertise", "channels": [
                {"id": 5, "topic": CMD_VEL_TOPIC, "encoding": encoding, "schemaName": schema_name},
                {"id": 6, "topic": "/chatter", "encoding": "json", "schemaName": "std_msgs/String"}]}))
            # the advertisement takes effect asynchronously: wait until the server has it
            await _wait_until(lambda: server.client_publish is not None
                              and server.client_publish.counts().channels == 1)
            await ws.send(_frame(5, encode(0.05, 0.0, 0.2)))
            await _wait_until(lambda: newest() == VelocityCommand(0.05, 0.0, 0.2))
            await ws.send(_frame(6, b'{"data": "hello"}'))  # another topic: ignored
            for i in range(8):  # 10 Hz, as the layout's panel: each one restarts the timeout
                await ws.send(_frame(5, encode(-0.02, 0.01 * i, 0.0)))
                await asyncio.sleep(0.1)
            await _wait_until(lambda: newest() == VelocityCommand(-0.02, 0.07, 0.0))
            last_good = teleop.latest()
            await ws.send(_frame(5, encode(float("nan"), 0.0, 0.0)) if encoding == "cdr"
                          else _frame(5, b'{"linear": {"x": NaN}}'))
            await ws.send(_frame(5, b"garbage"))
            await _wait_until(lambda: teleop.counters().bad_messages == 1)
            assert teleop.latest() == last_good  # neither replaced it
            await ws.send(_frame(5, encode(0.0, 0.0, 0.0)))  # the panel's stop on release
            await _wait_until(lambda: newest() == STOP)
            return dict(info)

    info = asyncio.run(run())
    assert "clientPublish" in info["capabilities"]
    assert set(info["supportedEncodings"]) == {"json", "cdr"}
    latest, counts = teleop.latest(), teleop.counters()
    assert latest is not None and (latest.source, latest.seq) == ("live", 10)
    assert latest.t_s <= now()  # arrival times on the HLC's clock
    assert (counts.accepted, counts.refused, counts.bad_messages) == (10, 1, 1)
    assert server.client_publish is not None
    client = server.client_publish.counts()
    assert (client.channels, client.channels_ignored, client.messages_ignored, client.handler_errors) == (
        1, 1, 1, 0)


def test_a_read_only_server_declares_no_client_publishing() -> None:
    pytest.importorskip("foxglove")
    websockets = pytest.importorskip("websockets")
    server = LiveServer(port=0)
    try:
        async def run() -> dict[str, Any]:
            async with websockets.connect(f"ws://127.0.0.1:{server.port}", subprotocols=SUBPROTOCOLS) as ws:
                return dict(json.loads(await asyncio.wait_for(ws.recv(), 5)))

        info = asyncio.run(run())
    finally:
        server.stop()
    assert "clientPublish" not in info["capabilities"] and server.client_publish is None


def test_the_shared_server_takes_client_topics_on_its_first_call(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("foxglove")
    monkeypatch.setattr(live, "_shared", None)
    teleop = TeleopInput()
    topics = [cmd_vel_topic(teleop)]
    try:
        first = live.live_server(0, client_topics=topics)
        assert live.live_server(0) is first  # a LiveSink's later call, without them: the same server
        assert live.live_server(0, client_topics=topics) is first
        with pytest.raises(LiveError, match="accepting client publishing on /cmd_vel"):
            live.live_server(0, client_topics=[cmd_vel_topic(TeleopInput())])
    finally:
        live.stop_live_server()
    monkeypatch.setattr(live, "_shared", None)
    try:
        live.live_server(0)
        with pytest.raises(LiveError, match="accepting client publishing on none"):
            live.live_server(0, client_topics=topics)
    finally:
        live.stop_live_server()


# ---- the layout's Teleop panel ------------------------------------------------------------------

def test_the_layout_has_a_teleop_panel_that_keeps_ahead_of_the_timeout() -> None:
    from config import load_config

    configs = json.loads(LAYOUT.read_text())["configById"]
    panels = {k: v for k, v in configs.items() if k.startswith("Teleop!")}
    assert len(panels) == 1
    (panel,) = panels.values()
    assert panel["topic"] == CMD_VEL_TOPIC  # published by the client, not a logged topic
    timeout_s = load_config().hlc.command.timeout_s
    # Foxglove's default is 1 Hz: slower than the timeout. At 10 Hz four lost messages in a row
    # still leave the robot walking
    assert panel["publishRate"] >= 10 and 1 / panel["publishRate"] <= timeout_s / 5
    fields = {"linear-x": "vx", "linear-y": "vy", "angular-z": "yaw_rate"}
    for button in ("upButton", "downButton", "leftButton", "rightButton"):
        assert panel[button]["field"] in fields, f"{button}: {panel[button]['field']} is not followed"
        value = panel[button]["value"]
        assert VelocityCommand(**{fields[panel[button]["field"]]: value}) != STOP
