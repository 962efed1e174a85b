"""The log core: CDR codec and schemas (mcaplog.cdr, .topics), writer, hand-off, reader."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_ros2.decoder import DecoderFactory

from mcaplog import topics as T
from mcaplog.cdr import PRIMITIVES, CdrCodec, Field, MessageDef
from mcaplog.errors import LogError, SchemaError
from mcaplog.handoff import InlineSink, PipeSink
from mcaplog.reader import iter_run, log_files, read_metadata, scan_file
from mcaplog.writer import Attachment, RunLogWriter, WriterOptions

RANGES = {"int8": (-128, 127), "uint8": (0, 255), "int16": (-2**15, 2**15 - 1), "uint16": (0, 2**16 - 1),
          "int32": (-2**31, 2**31 - 1), "uint32": (0, 2**32 - 1), "int64": (-2**63, 2**63 - 1),
          "uint64": (0, 2**64 - 1)}


def values_for(f: Field) -> st.SearchStrategy[Any]:
    if f.type == "string":
        return st.text(max_size=20)
    if f.type == "bool":
        one: st.SearchStrategy[Any] = st.booleans()
    elif f.type == "float64":
        one = st.floats(allow_nan=False)
    elif f.type == "float32":
        one = st.floats(width=32, allow_nan=False)
    else:
        lo, hi = RANGES[f.type]
        one = st.integers(lo, hi)
    if f.length is None:
        return one
    if f.length == 0:
        return st.lists(one, max_size=12)
    return st.lists(one, min_size=f.length, max_size=f.length)


fields = st.tuples(
    st.sampled_from([f"f{i}" for i in range(8)]),
    st.sampled_from([*PRIMITIVES, "string"]),
    st.sampled_from([None, 0, 3]),
).filter(lambda t: not (t[1] == "string" and t[2] is not None)).map(lambda t: Field(*t))


@st.composite
def message_and_values(draw: st.DrawFn) -> tuple[MessageDef, dict[str, Any]]:
    fs = draw(st.lists(fields, min_size=1, max_size=8, unique_by=lambda f: f.name))
    msg = MessageDef("test/Random", tuple(fs))
    return msg, {f.name: draw(values_for(f)) for f in fs}


def ros2_decode(msg: MessageDef, data: bytes) -> Any:
    """mcap_ros2's own decoder, from our schema text: an independent reading of our bytes."""
    from mcap.records import Schema

    schema = Schema(id=1, name=msg.name, encoding="ros2msg", data=msg.ros2msg().encode())
    decoder = DecoderFactory().decoder_for("cdr", schema)
    assert decoder is not None
    return decoder(data)


def same(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return a == b or (a != a and b != b)
    if isinstance(a, (list, tuple, bytes)) or (hasattr(b, "__len__") and not isinstance(b, str)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


@settings(max_examples=150, deadline=None)
@given(message_and_values())
def test_cdr_round_trip_and_mcap_ros2_reads_our_bytes(case: tuple[MessageDef, dict[str, Any]]) -> None:
    msg, values = case
    codec = CdrCodec(msg)
    data = codec.encode(values)
    back = codec.decode(data)
    for f in msg.fields:
        expected = values[f.name]
        if f.type == "bool" and f.length is not None:
            expected = [bool(v) for v in expected]
        assert same(back[f.name], expected), f.name
    theirs = ros2_decode(msg, data)
    for f in msg.fields:
        got = getattr(theirs, f.name)
        if f.type == "bool" and f.length is not None:
            got = [bool(v) for v in got]
        if f.type == "uint8" and f.length is not None:
            got = list(got)
        assert same(got, back[f.name]), f.name


def test_golden_ticks_bytes() -> None:
    codec = CdrCodec(T.TICKS)
    data = codec.encode({"first_tick": 200, "tick_hz": 8000, "valve_mask": [1, 2**47],
                         "adc_channel": [3], "adc_raw": [4095], "adc_tick": [7]})
    assert data.hex() == (
        "00010000" "c800000000000000" "401f0000"  # header, first_tick, tick_hz
        "02000000" "0100000000000000" "0000000000800000"  # 2 masks (8-aligned already)
        "01000000" "0300"  # one channel
        "0000" "01000000" "ff0f"  # pad to 4, one raw
        "0000" "01000000" "07000000"  # pad to 4, one tick
    )


def test_encode_and_decode_errors_say_what_is_wrong() -> None:
    codec = CdrCodec(T.BODY_POSE)
    with pytest.raises(SchemaError, match="BodyPose: 2 values for 6 fields"):
        codec.encode((1.0, 2.0))
    ticks = CdrCodec(T.TICKS)
    with pytest.raises(SchemaError, match="cannot encode"):
        ticks.encode({"first_tick": -1, "tick_hz": 1, "valve_mask": [], "adc_channel": [],
                      "adc_raw": [], "adc_tick": []})
    good = codec.encode((0, 0, 0, 0, 0, 0))
    with pytest.raises(SchemaError, match="truncated at field yaw"):
        codec.decode(good[:-3])
    with pytest.raises(SchemaError, match="2 bytes left"):
        codec.decode(good + b"\0\0")
    with pytest.raises(SchemaError, match="not little-endian CDR"):
        codec.decode(b"\x00\x00\x00\x00" + good[4:])
    with pytest.raises(SchemaError, match="unknown type"):
        Field("x", "float16")


def test_json_schemas_validate_their_messages() -> None:
    topic = T.BY_NAME["/hlc/commands"]
    ok = {"period": 3, "message": "DUTY", "fields": {"duty": [1, 2]}}
    assert T.decode(topic, T.encode_json(topic, ok)) == ok
    with pytest.raises(SchemaError, match="missing required field 'fields'"):
        T.decode(topic, b'{"period": 3, "message": "DUTY"}')
    with pytest.raises(SchemaError, match="period: expected integer, got str"):
        T.decode(topic, b'{"period": "3", "message": "DUTY", "fields": {}}')
    with pytest.raises(SchemaError, match="not JSON"):
        T.decode(topic, b"\xff")


def test_catalog_has_the_pinned_topics_with_their_schemas() -> None:
    ticks = T.BY_NAME["/llc/ticks"]
    assert (ticks.schema_name, ticks.schema_encoding, ticks.message_encoding) == (
        "robot3/Ticks", "ros2msg", "cdr")
    assert [f.declaration for f in T.TICKS.fields] == [
        "uint64 first_tick", "uint32 tick_hz", "uint64[] valve_mask", "uint16[] adc_channel",
        "uint16[] adc_raw", "uint32[] adc_tick"]
    body = T.BY_NAME["/sim/body"]
    assert body.schema_name == "robot3/BodyPose"
    assert [f.declaration for f in T.BODY_POSE.fields] == [f"float64 {n}" for n in
                                                           ("x", "y", "z", "roll", "pitch", "yaw")]
    assert len({t.name for t in T.TOPICS}) == len(T.TOPICS)


def pose(i: int) -> bytes:
    return T.codec(T.BY_NAME["/sim/body"]).encode((i * 0.1, 0.0, 0.2, 0.0, 0.0, 0.0))


def test_writer_round_trip_with_metadata_and_attachments(tmp_path: Path) -> None:
    meta = {"robot3.run": {"command": "robot3 sim", "version": "0.1.0"}}
    att = [Attachment("robot.xml", "text/xml", b"<m/>")]
    with RunLogWriter(tmp_path, "sim", metadata=meta, attachments=att) as w:
        for i in range(10):
            w.write("/sim/body", 1_000_000_000 + i * 10_000_000, pose(i))
    scan, msgs = scan_file(tmp_path / "sim.mcap")
    assert scan.complete and not scan.error and scan.messages == 10
    assert scan.metadata == meta and [a.name for a in scan.attachments] == ["robot.xml"]
    assert [m.sequence for m in msgs] == list(range(10)) and msgs[3].schema_name == "robot3/BodyPose"
    assert T.decode(T.BY_NAME["/sim/body"], msgs[3].data)["x"] == pytest.approx(0.3)
    topics = {c.topic for c in scan.channels.values()}
    assert topics == {t.name for t in T.topics_of("sim")}  # every topic registered up front
    assert read_metadata(tmp_path) == meta


def test_writer_refuses_unknown_topics_and_writes_after_close(tmp_path: Path) -> None:
    w = RunLogWriter(tmp_path, "hlc")
    with pytest.raises(LogError, match="hlc log has no topic '/llc/ticks'"):
        w.write("/llc/ticks", 0, b"")
    w.close()
    with pytest.raises(LogError, match="closed"):
        w.write("/hlc/state", 0, b"{}")


def test_rotation_by_log_time_and_a_run_directory_reads_in_order(tmp_path: Path) -> None:
    opts = WriterOptions(rotate_ns=1_000_000_000)
    with RunLogWriter(tmp_path, "sim", options=opts) as w:
        for i in range(35):
            w.write("/sim/body", i * 100_000_000, pose(i))
    names = [p.name for p in log_files(tmp_path)]
    assert names == ["sim-001.mcap", "sim-002.mcap", "sim-003.mcap", "sim.mcap"]
    times = [m.log_time_ns for m in iter_run(tmp_path)]
    assert times == [i * 100_000_000 for i in range(35)]
    window = [m.log_time_ns for m in iter_run(tmp_path, start_ns=1_000_000_000, end_ns=1_500_000_000)]
    assert window == [i * 100_000_000 for i in range(10, 15)]


def test_truncated_file_reads_up_to_its_last_flushed_chunk(tmp_path: Path) -> None:
    w = RunLogWriter(tmp_path, "sim")  # flushes every 250 ms of log time
    for i in range(100):
        w.write("/sim/body", i * 10_000_000, pose(i))  # 1 s of 100 Hz
    w.flush()
    size = (tmp_path / "sim.mcap").stat().st_size
    for i in range(100, 120):
        w.write("/sim/body", i * 10_000_000, pose(i))  # not flushed: lost in a crash
    data = (tmp_path / "sim.mcap").read_bytes()[:size]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data)
    scan, msgs = scan_file(cut)
    assert not scan.complete and "footer" in scan.error
    assert len(msgs) == 100 and scan.last_ns == 990_000_000
    # cut anywhere in the last second: what was flushed before the cut chunk survives
    for end in range(size - 900, size, 41):
        part = tmp_path / f"part{end}.mcap"
        part.write_bytes(data[:end])
        scan2, msgs2 = scan_file(part)
        assert not scan2.complete and scan2.error
        assert [m.sequence for m in msgs2] == list(range(len(msgs2)))  # a prefix, no gap
        assert scan2.last_ns is not None and 990_000_000 - scan2.last_ns <= 260_000_000


def test_inline_sink(tmp_path: Path) -> None:
    sink = InlineSink(RunLogWriter(tmp_path, "sim"))
    assert sink.put("/sim/body", 5, pose(1))
    sink.close()
    assert [m.log_time_ns for m in iter_run(tmp_path)] == [5]


def test_pipe_sink_round_trip_and_stats(tmp_path: Path) -> None:
    sink = PipeSink(tmp_path, "sim", metadata={"robot3.run": {"process": "sim"}},
                    attachments=[Attachment("a.txt", "text/plain", b"hello")])
    for i in range(2000):
        assert sink.put("/sim/body", i * 1_000_000, pose(i))
    assert sink.close() == 0
    scan, msgs = scan_file(tmp_path / "sim.mcap")
    assert scan.complete and scan.metadata == {"robot3.run": {"process": "sim"}}
    bodies = [m for m in msgs if m.topic == "/sim/body"]
    assert [m.log_time_ns for m in bodies] == [i * 1_000_000 for i in range(2000)]
    stats = [json.loads(m.data) for m in msgs if m.topic == "/sim/log_stats"]
    assert stats and stats[-1]["dropped"] == 0 and stats[-1]["records"] >= 2000
    assert scan.attachments[0].data == b"hello"


def test_pipe_sink_drops_and_counts_when_the_writer_is_stopped(tmp_path: Path) -> None:
    sink = PipeSink(tmp_path, "sim", metadata={}, buffer_bytes=64 * 1024)
    os.kill(sink._proc.pid, signal.SIGSTOP)  # the writer falls (infinitely) behind
    try:
        results = [sink.put("/sim/body", i, pose(i)) for i in range(20_000)]  # ~1.3 MB
    finally:
        os.kill(sink._proc.pid, signal.SIGCONT)
    assert not all(results) and sink.dropped == results.count(False) > 0
    assert sink.close() == 0
    scan, msgs = scan_file(tmp_path / "sim.mcap")
    assert scan.complete
    kept = sum(1 for m in msgs if m.topic == "/sim/body")
    assert kept == results.count(True)
    assert json.loads([m for m in msgs if m.topic == "/sim/log_stats"][-1].data)["dropped"] == sink.dropped


def test_pipe_sink_frames_each_record_and_reports_drops_before_the_next(tmp_path: Path) -> None:
    from mcaplog.handoff import RECORD_HEADER, WRITE_AT

    sink = PipeSink(tmp_path, "sim", metadata={}, buffer_bytes=1000)
    index = {t.name: i for i, t in enumerate(T.topics_of("sim"))}
    sends: list[bool] = []
    sink._send = lambda wait: sends.append(wait)  # type: ignore[method-assign]  # the writer takes nothing
    base = len(sink._buf)  # the metadata record
    a, b = pose(1), T.codec(T.BY_NAME["/sim/air"]).encode((7, [1.5, -2.0]))
    assert sink.put("/sim/body", 10, a) and sink.put("/sim/air", 5, b)

    def frame(idx: int, t: int, payload: bytes) -> bytes:
        return RECORD_HEADER.pack(idx, len(payload), t) + payload
    expected = frame(index["/sim/body"], 10, a) + frame(index["/sim/air"], 5, b)
    assert bytes(sink._buf[base:]) == expected and sink.records == 2 and sink._newest_ns == 10
    while sink.put("/sim/body", 20, a):  # fills the buffer: then one is dropped, and counted
        expected += frame(index["/sim/body"], 20, a)
    assert bytes(sink._buf[base:]) == expected and sink.dropped == 1 and sends[-1] is False
    assert len(sink._buf) + RECORD_HEADER.size + len(a) > 1000
    del sink._buf[:]  # the writer took it all: the next record comes after the count of drops
    assert sink.put("/sim/air", 30, b)
    report = json.dumps({"dropped": 1}).encode()
    assert bytes(sink._buf) == frame(0xFFFF, 0, report) + frame(index["/sim/air"], 30, b)
    assert sink.put("/sim/air", 31, b) and bytes(sink._buf).count(report) == 1  # reported once
    sink.buffer_bytes = 10 * WRITE_AT
    del sink._buf[:]
    n = len(sends)
    sink.put("/sim/joints", 40, bytes(WRITE_AT - RECORD_HEADER.size - 1))
    assert sends[n:] == []
    sink.put("/sim/joints", 41, b"")  # one byte short, then past WRITE_AT
    assert sends[n:] == [False]  # sent at once, not waiting
    del sink._buf[:]
    sink.put("/sim/joints", 42, bytes(WRITE_AT - RECORD_HEADER.size))  # exactly WRITE_AT
    assert sends[n:] == [False, False]
    del sink._send
    assert sink.close() == 0
    with pytest.raises(LogError, match="closed"):
        sink.put("/sim/body", 50, a)


PRODUCER = """
import sys, time
from mcaplog.handoff import PipeSink
from mcaplog import topics as T
codec = T.codec(T.BY_NAME["/sim/body"])
sink = PipeSink(sys.argv[1], "sim", metadata={})
i = 0
while True:
    sink.put("/sim/body", i * 1_000_000, codec.encode((i, 0, 0, 0, 0, 0)))
    sink.pump()
    if i == 500:
        print(sink._proc.pid, flush=True)
    i += 1
    time.sleep(0.0002)
"""


def test_kill_9_of_the_producer_still_leaves_a_finished_file(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", PRODUCER, str(tmp_path)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    writer_pid = int(proc.stdout.readline())
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # the writer sees end-of-file and finishes the file
        try:
            os.kill(writer_pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    scan, _msgs = scan_file(tmp_path / "sim.mcap")
    assert scan.complete and scan.messages > 500


def test_a_crash_image_of_the_writer_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    """What the OS holds of an unfinished file at any moment is what a kill -9 leaves."""
    w = RunLogWriter(tmp_path, "sim")
    codec = T.codec(T.BY_NAME["/sim/body"])
    for i in range(3000):  # 3 s of log time at 1 kHz
        w.write("/sim/body", i * 1_000_000, codec.encode((i, 0, 0, 0, 0, 0)))
        if i % 97 == 0 or i == 2999:
            image = tmp_path / "image.mcap"
            image.write_bytes((tmp_path / "sim.mcap").read_bytes())
            scan, msgs = scan_file(image)
            assert not scan.complete
            assert [m.sequence for m in msgs] == list(range(len(msgs)))
            last = scan.last_ns if scan.last_ns is not None else -1
            assert i * 1_000_000 - last <= 250_000_000


def test_kill_9_of_the_writer_leaves_a_readable_prefix(tmp_path: Path) -> None:
    sink = PipeSink(tmp_path, "sim", metadata={}, blocking=True)
    codec = T.codec(T.BY_NAME["/sim/body"])
    for i in range(3000):
        sink.put("/sim/body", i * 1_000_000, codec.encode((i, 0, 0, 0, 0, 0)))
    sink._send(wait=True)
    os.kill(sink._proc.pid, signal.SIGKILL)
    sink._proc.wait()
    with pytest.raises(LogError, match="writer exited"):
        for i in range(3000, 100_000):
            sink.put("/sim/body", i * 1_000_000, codec.encode((i, 0, 0, 0, 0, 0)))
        sink._send(wait=True)
    scan, msgs = scan_file(tmp_path / "sim.mcap")
    assert not scan.complete
    values = [struct.unpack_from("<d", m.data, 4)[0] for m in msgs if m.topic == "/sim/body"]
    assert values == [float(i) for i in range(len(values))]  # a prefix, in order, no gap


def test_joint_period_carries_the_law_record_and_older_messages_still_decode() -> None:
    topic = T.BY_NAME["/llc/joints"]
    names = [f.name for f in T.JOINT_PERIOD.fields]
    assert names[6:] == ["mode", "setpoint", "torque", "velocity", "fault"]  # appended after mode
    nan = float("nan")
    body = {"first_tick": 100, "pot_raw": [2000, 2100], "angle": [0.5, 0.75], "strain_raw": [1, 2, 3],
            "duty_extensor": [30, 255], "duty_flexor": [0, 255], "mode": [3, 0], "setpoint": [0.25, nan],
            "torque": [-1.5, nan], "velocity": [0.125, nan], "fault": [0, 0]}
    got = T.decode(topic, T.codec(topic).encode(body))
    assert got["mode"] == [3, 0] and got["fault"] == [0, 0]
    assert got["setpoint"][0] == 0.25 and got["torque"][0] == -1.5 and got["velocity"][0] == 0.125
    assert all(v != v for v in (got["setpoint"][1], got["torque"][1], got["velocity"][1]))
    # a message of a log written before the law's record: the appended fields come back empty
    old = CdrCodec(MessageDef(T.JOINT_PERIOD.name, T.JOINT_PERIOD.fields[:7]))
    older = T.decode(topic, old.encode({k: body[k] for k in names[:7]}))
    assert older["mode"] == [3, 0] and older["angle"] == [0.5, 0.75]
    assert older["setpoint"] == older["torque"] == older["velocity"] == older["fault"] == []
    with pytest.raises(SchemaError):  # neither version: still refused
        T.decode(topic, old.encode({k: body[k] for k in names[:7]})[:-3])


def test_docs_logs_md_is_the_catalog() -> None:
    from mcaplog.docgen import render

    doc = (Path(__file__).resolve().parents[1] / "docs" / "LOGS.md").read_text()
    assert doc == render(), "docs/LOGS.md is stale: python -m mcaplog.docgen > docs/LOGS.md"
    for topic in T.TOPICS:
        assert f"### `{topic.name}`" in doc
