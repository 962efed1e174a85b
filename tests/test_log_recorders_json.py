"""The recorders' compact JSON: the bytes `json.dumps` writes, a value at a time (the LLC's,
`compact_json`) or whole (the HLC's, `whole_json`); and what each recorder puts on its JSON
topics is those bytes."""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass
from typing import Any

from hypothesis import given
from hypothesis import strategies as st

from config import load_config
from mcaplog.recorders import HlcRecorder, LlcRecorder, compact_json, event_body, whole_json


def dumps(body: Any) -> bytes:
    return json.dumps(body, separators=(",", ":")).encode()


class Level(enum.IntEnum):
    LOW = 1


class Metres(float):
    pass


class Name(str):
    pass


scalars = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True)
           | st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 1e300, 5e-324]) | st.text()
           | st.sampled_from([Level.LOW, Metres(2.5), Metres(math.inf), Name("é\n")]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.lists(inner, max_size=4).map(tuple)
                      | st.dictionaries(st.text(), inner, max_size=4), max_leaves=12)
keys = st.text() | st.sampled_from(["tick", "late_p50_us", "é", "\x00", '"'])


@given(st.dictionaries(keys, values, max_size=6))
def test_compact_json_is_json_dumps_byte_for_byte(body: dict[str, object]) -> None:
    assert compact_json(body) == dumps(body)


@given(st.dictionaries(keys, values, max_size=6))
def test_whole_json_is_json_dumps_byte_for_byte(body: dict[str, object]) -> None:
    assert whole_json(body) == dumps(body)


def test_keys_json_dumps_would_convert_are_written_as_it_writes_them() -> None:
    body = {1: "a", "b": [math.inf], None: 2, 2.5: True}
    assert compact_json(body) == dumps(body)  # type: ignore[arg-type]
    assert whole_json(body) == dumps(body)  # type: ignore[arg-type]


def test_what_json_dumps_refuses_is_refused() -> None:
    for body in ({"a": b"x"}, {"a": {1j: 1}}, {"a": [object()]}):
        for encode in (compact_json, whole_json):
            try:
                dumps(body)
            except TypeError:
                pass
            else:
                raise AssertionError(body)
            try:
                encode(body)
            except TypeError:
                continue
            raise AssertionError(f"{encode.__name__} wrote {body}")


class Puts:
    """A sink that keeps what is put."""

    dropped = 0
    records = 0

    def __init__(self) -> None:
        self.got: list[tuple[str, int, bytes]] = []

    def put(self, topic: str, log_time_ns: int, payload: bytes) -> bool:
        self.got.append((topic, log_time_ns, payload))
        return True

    def pump(self) -> None:
        pass

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        pass

    def end(self) -> None:
        pass

    def close(self) -> int:
        return 0


@dataclass(frozen=True)
class JointSetpoints:
    position: tuple[int, ...]
    raw: bytes


def test_each_recorder_puts_json_dumps_bytes_on_its_json_topics() -> None:
    cfg = load_config()
    status = {"tick": 20000, "overruns": 0, "late_p50_us": 0.0, "late_max_us": 12.5, "estop": False,
              "link": {"frames_in": 421, "stale": 0}, "loop_latency_ms": math.nan, "command_age": None,
              "who": "llc"}
    sink = Puts()
    llc = LlcRecorder(sink, cfg, 0)
    llc.status(5, status)
    llc.take(6, 15, 1500, "boundary", 0, 14, False)
    llc.event(7, "info", "parameter L1.ctf.mode: disabled -> position+ff")
    hlc = HlcRecorder(sink, 0, cfg.llc.tick_hz)
    state = {"period": 200, "scenario": "walk",
             "plan": {"t": 2.475, "cop": [-0.0079, 0.0021], "x": -math.inf}}
    hlc.state(8, state)
    hlc.command(9, 12, JointSetpoints(position=(3663, 2234), raw=b"\x01\xff"))
    hlc.event(10, "warning", "link lost")
    take = {"period": 15, "tick": 1500, "kind": "boundary", "frames": 0, "sensor": 14,
            "valves_stopped": False}
    command = {"period": 12, "message": "JointSetpoints", "fields": {"position": [3663, 2234], "raw": "01ff"}}
    assert sink.got == [
        ("/llc/status", 5, dumps(status)), ("/llc/takes", 6, dumps(take)),
        # events: json.dumps' default separators, as before
        ("/llc/events", 7, json.dumps(event_body(7, "info", "parameter L1.ctf.mode: disabled -> position+ff",
                                                 "llc")).encode()),
        ("/hlc/state", 8, dumps(state)), ("/hlc/commands", 9, dumps(command)),
        ("/hlc/events", 10, json.dumps(event_body(10, "warning", "link lost", "hlc")).encode()),
    ]
    assert sink.got[2][2].startswith(b'{"timestamp": {"sec": 0, "nsec": 7}, "level": 2, "message": ')
