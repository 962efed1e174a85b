"""What each process logs, encoded for the catalog's topics and handed to its sink.

One recorder per process (`LlcRecorder`, `HlcRecorder`, `SimRecorder`), each turning the
controller's own records into messages: a scheduler frame into `/llc/ticks` and `/llc/joints`,
a link frame into `/<process>/link`, the plant's truth rows into `/sim/*`. They are called
from the link thread or the lockstep loop, never from the tick. Time: every recorder gets the
log time of its process's clock zero (`time0_ns`, Unix ns) and the tick rate, so a tick's log
time is time0 + tick / tick_hz exactly: in simulation the three files share one clock.

`open_sink` starts a process's writer with the run's metadata: the resolved config (as JSON),
software version, command line, clock; and attachments (the simulator's MJCF and calibration).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from config.schema import Robot3Config
from mcaplog import topics as T
from mcaplog.handoff import LogSink, PipeSink
from mcaplog.topics import LOG_LEVELS, Process
from mcaplog.writer import Attachment, WriterOptions

VERSION = "0.1.0"


def writer_options(cfg: Robot3Config) -> WriterOptions:
    log = cfg.log
    return WriterOptions(flush_interval_ns=log.flush_ms * 1_000_000, chunk_bytes=log.chunk_kib * 1024,
                         rotate_bytes=round(log.rotate_mb * 1e6), rotate_ns=round(log.rotate_s * 1e9),
                         compression=log.compression)


def run_metadata(cfg: Robot3Config, process: Process, clock: dict[str, str],
                 argv: Sequence[str] | None = None) -> dict[str, dict[str, str]]:
    command = " ".join(argv if argv is not None else ["robot3", *sys.argv[1:]])
    return {
        "robot3.run": {"process": process, "version": VERSION, "command": command,
                       "python": platform.python_version(), "host": platform.node()},
        "robot3.config": {"json": json.dumps(dataclasses.asdict(cfg), sort_keys=True)},
        "robot3.clock": dict(clock),
    }


def open_sink(directory: str | Path, process: Process, cfg: Robot3Config, clock: dict[str, str], *,
              attachments: Sequence[Attachment] = (), blocking: bool = False,
              argv: Sequence[str] | None = None, cpus: frozenset[int] | None = None) -> PipeSink:
    """The writer process for `process`'s file in `directory`, fed through a pipe; on `cpus`
    if given (`writer_cpus`: off the producer's CPU)."""
    return PipeSink(directory, process, metadata=run_metadata(cfg, process, clock, argv),
                    attachments=attachments, options=writer_options(cfg), blocking=blocking,
                    buffer_bytes=round(cfg.log.buffer_mb * 1e6), cpus=cpus)


def make_sink(directory: str | Path | None, process: Process, cfg: Robot3Config, clock: dict[str, str], *,
              attachments: Sequence[Attachment] = (), blocking: bool = False,
              cpus: frozenset[int] | None = None, live_port: int | None = None) -> LogSink:
    """The sink a process logs to: its file in `directory`, the live view on `live_port`
    (`mcaplog.live`, the optional foxglove-sdk), or both; at least one must be asked for."""
    sinks: list[LogSink] = []
    if directory is not None:
        sinks.append(open_sink(directory, process, cfg, clock, attachments=attachments, blocking=blocking,
                               cpus=cpus))
    if live_port is not None:
        from mcaplog.live import LiveSink, live_server

        sinks.append(LiveSink(process, server=live_server(live_port)))
    if not sinks:
        raise ValueError("make_sink: neither a directory nor a live port")
    if len(sinks) == 1:
        return sinks[0]
    from mcaplog.live import TeeSink

    return TeeSink(*sinks)


def writer_cpus(avoid: Sequence[int]) -> frozenset[int] | None:
    """The CPUs a writer may use: all this process may now, minus `avoid` (call it before the
    producer pins itself); None if that leaves none or there is nothing to avoid."""
    if not avoid or not hasattr(os, "sched_getaffinity"):
        return None
    left = frozenset(os.sched_getaffinity(0)) - set(avoid)
    return left or None


def event_body(time_ns: int, level: str, message: str, name: str) -> dict[str, Any]:
    return {"timestamp": {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000},
            "level": LOG_LEVELS[level], "message": message, "name": name, "file": "", "line": 0}


# What `json.dumps(value, separators=(",", ":"))` builds on every call (a new JSONEncoder:
# more than the encoding of a small value), made once: its `encode` writes the same text.
_COMPACT = json.JSONEncoder(separators=(",", ":"))
_encode = _COMPACT.encode
_string = json.encoder.encode_basestring_ascii  # what the encoder writes a str with (ensure_ascii)


def compact_json(body: dict[str, Any]) -> bytes:
    """`json.dumps(body, separators=(",", ":"))`, the same bytes, one top-level value a call.

    The LLC's recorders run in its link thread beside the tick, and one C call holds the GIL
    for all of its length: the whole /llc/status at once is about 30 µs here, which a tick
    waking during it waits out (docs/DEPLOY.md, the GIL rule); a value at a time, the tick can
    take the GIL between them. A str, int, finite float, bool or None (of exactly that type)
    is written here as the encoder writes it; anything else by the encoder."""
    parts = []
    for key, value in body.items():
        if type(key) is not str:  # the rest as json.dumps would write it
            return _encode(body).encode()
        kind = type(value)
        if kind is str:
            text = _string(value)
        elif kind is int:
            text = int.__repr__(value)
        elif kind is float and value - value == 0.0:  # finite (NaN and the infinities: the encoder)
            text = float.__repr__(value)
        elif kind is bool:
            text = "true" if value else "false"
        elif value is None:
            text = "null"
        else:
            text = _encode(value)
        parts.append(f"{_string(key)}:{text}")
    return ("{" + ",".join(parts) + "}").encode()


def whole_json(body: dict[str, Any]) -> bytes:
    """`json.dumps(body, separators=(",", ":"))`, the same bytes, in one call: for the
    processes without a tick beside them (the HLC)."""
    return _encode(body).encode()


class _Recorder:
    process: Process

    def __init__(self, sink: LogSink, time0_ns: int, tick_hz: int) -> None:
        self.sink = sink
        self.time0_ns = time0_ns
        self.tick_hz = tick_hz
        self._link = T.codec(T.LINK_TOPIC[self.process]) if self.process in T.LINK_TOPIC else None

    def tick_time(self, tick: int) -> int:
        return self.time0_ns + tick * 1_000_000_000 // self.tick_hz

    def link_frame(self, time_ns: int, direction: int, raw: bytes, result: str, msg_type: int,
                   seq: int) -> None:
        assert self._link is not None
        self.sink.put(f"/{self.process}/link", time_ns,
                      self._link.encode((direction, msg_type, seq, result, raw)))

    def event(self, time_ns: int, level: str, message: str) -> None:
        self.sink.put(f"/{self.process}/events", time_ns,
                      json.dumps(event_body(time_ns, level, message, self.process)).encode())

    def json(self, topic: str, time_ns: int, body: dict[str, Any]) -> None:
        self.sink.put(topic, time_ns, compact_json(body))


class TickFrame(Protocol):
    """What the LLC recorder reads of one scheduler frame (`llc.frames.FrameRecord`)."""

    first_tick: int
    tick_hz: int
    samples: int
    valve_mask: list[int]
    adc_channel: list[int]
    adc_raw: list[int]
    adc_tick: list[int]
    duty: list[int]  # by valve; `topics.DUTY_DISABLED` when its joint was off
    mode: list[int]  # by joint (empty: a frame without the law's record)
    setpoint: list[float]
    torque: list[float]
    velocity: list[float]
    fault: list[int]


class LlcRecorder(_Recorder):
    process: Process = "llc"

    def __init__(self, sink: LogSink, cfg: Robot3Config, time0_ns: int) -> None:
        super().__init__(sink, time0_ns, cfg.llc.tick_hz)
        self._ticks = T.codec(T.BY_NAME["/llc/ticks"])
        self._joints = T.codec(T.BY_NAME["/llc/joints"])
        joints = cfg.robot.joints
        self._pot = [j.pot_channel for j in joints]
        self._strain = [ch for leg in cfg.robot.legs for ch in leg.strain_channels]
        self._joint_cfg = joints
        self._bits = cfg.robot.adc.bits
        self._pot_margin = cfg.robot.adc.pot_margin_rad
        self._valves = [(j.extensor_valve, j.flexor_valve) for j in joints]
        self._latest = [0] * cfg.robot.adc.channels  # counts carried over frames (a slot may skip one)
        self.frames = 0

    def frame(self, rec: TickFrame) -> None:
        """`/llc/ticks` and `/llc/joints` of one scheduler frame."""
        n = rec.samples
        t = self.tick_time(rec.first_tick)
        chans, raws = rec.adc_channel[:n], rec.adc_raw[:n]
        self.sink.put("/llc/ticks", t, self._ticks.encode(
            (rec.first_tick, rec.tick_hz, rec.valve_mask, chans, raws, rec.adc_tick[:n])))
        latest = self._latest
        for ch, raw in zip(chans, raws, strict=True):
            latest[ch] = raw
        pot = [latest[ch] for ch in self._pot]
        bits = self._bits
        margin = self._pot_margin
        angle = [j.angle_of_counts(c, bits, margin) for c, j in zip(pot, self._joint_cfg, strict=True)]
        duty = rec.duty
        ext = [duty[e] for e, _ in self._valves]
        flex = [duty[f] for _, f in self._valves]
        # the law's own per-joint record of this frame (`FrameRecord.mode` ...: written in the
        # tick that ran it); a record without them (joints=0) as before: 0 disabled, 1 open-loop
        if len(rec.mode) == len(ext):
            mode, setpoint, torque = rec.mode, rec.setpoint, rec.torque
            velocity, fault = rec.velocity, rec.fault
        else:
            mode = [0 if e == T.DUTY_DISABLED else 1 for e in ext]
            setpoint = torque = velocity = [math.nan] * len(ext)
            fault = [0] * len(ext)
        self.sink.put("/llc/joints", t, self._joints.encode(
            (rec.first_tick, pot, angle, [latest[ch] for ch in self._strain], ext, flex, mode,
             setpoint, torque, velocity, fault)))
        self.frames += 1

    def status(self, time_ns: int, body: dict[str, Any]) -> None:
        self.json("/llc/status", time_ns, body)

    def take(self, time_ns: int, period: int, tick: int, kind: str, frames: int, sensor: int,
             valves_stopped: bool) -> None:
        self.json("/llc/takes", time_ns, {"period": period, "tick": tick, "kind": kind, "frames": frames,
                                          "sensor": sensor, "valves_stopped": valves_stopped})


class HlcRecorder(_Recorder):
    """The HLC's records. The HLC runs in its own process (or the lockstep loop), with no
    tick to hand the GIL to: its JSON is encoded whole (`whole_json`), not a value at a time."""

    process: Process = "hlc"

    def json(self, topic: str, time_ns: int, body: dict[str, Any]) -> None:
        self.sink.put(topic, time_ns, whole_json(body))

    def command(self, time_ns: int, period: int, message: object) -> None:
        # shallow: catalog messages hold scalars and tuples of scalars (json writes tuples as lists);
        # dataclasses.asdict's deep copy cost more than the rest of the HLC's logging together
        names = _FIELD_NAMES.get(type(message))
        if names is None:
            names = _FIELD_NAMES[type(message)] = tuple(
                f.name for f in dataclasses.fields(message)) if dataclasses.is_dataclass(message) else ()
        fields = {n: _plain(getattr(message, n)) for n in names}
        self.json("/hlc/commands", time_ns, {"period": period, "message": type(message).__name__,
                                             "fields": fields})

    def state(self, time_ns: int, body: dict[str, Any]) -> None:
        self.json("/hlc/state", time_ns, body)


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _plain(value: Any) -> Any:
    """JSON-ready: bytes as hex (tuples of numbers json writes as they are)."""
    if isinstance(value, (bytes, bytearray)):
        return value.hex()
    return value


class TruthRing(Protocol):
    """The simulated plant's ring of ground-truth rows (`sim_backend.truth.TruthRecorder`), as
    the log drains it: named column slices, and every row since the last drain."""

    columns: dict[str, slice]

    def drain(self) -> Any: ...


class SimRecorder(_Recorder):
    """The plant's truth rows (`sim_backend.truth`) as `/sim/*` messages."""

    process: Process = "sim"

    def __init__(self, sink: LogSink, tick_hz: int, time0_ns: int, columns: dict[str, slice]) -> None:
        super().__init__(sink, time0_ns, tick_hz)
        self.columns = columns
        self._body = T.codec(T.BY_NAME["/sim/body"])
        self._twist = T.codec(T.BY_NAME["/sim/body_twist"])
        self._joints = T.codec(T.BY_NAME["/sim/joints"])
        self._air = T.codec(T.BY_NAME["/sim/air"])
        self._feet = T.codec(T.BY_NAME["/sim/feet"])
        self.rows = 0

    def truth(self, rows: Any) -> None:
        """Rows drained from a `TruthRecorder` (numpy, one per sample)."""
        c = self.columns
        for row in rows:
            tick = int(row[0])
            t = self.tick_time(tick)
            vals = row.tolist()
            pose = vals[c["body_pose"]]
            twist = vals[c["body_velocity"]]
            put = self.sink.put
            put("/sim/body", t, self._body.encode(pose))
            put("/sim/body_twist", t, self._twist.encode((tick, twist[:3], twist[3:])))
            put("/sim/joints", t, self._joints.encode(
                (tick, vals[c["joint_angles"]], vals[c["joint_velocities"]], vals[c["joint_torques"]])))
            put("/sim/air", t, self._air.encode((tick, vals[c["chamber_pressures"]])))
            put("/sim/feet", t, self._feet.encode(
                (tick, vals[c["foot_forces"]], [v > 0.5 for v in vals[c["contacts"]]])))
            self.rows += 1
