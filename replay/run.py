"""What both replays need from a recorded run: its config, its clock, its topics, a fake port.

A replay rebuilds the controller from the run's own resolved config (the `robot3.config`
metadata record), never from the config installed now, so a run recorded with other
settings replays as it ran. Each process's metadata is read from that process's own files:
every file of a run directory carries a `robot3.clock` record, and the HLC's clock zero is not
the LLC's in a realtime run.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from config.schema import Robot3Config
from mcaplog import topics as T
from mcaplog.errors import LogError
from mcaplog.reader import iter_file, read_metadata
from mcaplog.runs import files_by_process
from protocol.catalog import Message
from protocol.transport import Buffer, Transport


class ReplayError(LogError):
    """The run cannot be replayed as asked: a file, a record or a sample it needs is missing."""


@dataclass(frozen=True)
class RunClock:
    source: str  # "simulated" (a lockstep run) or "realtime" (the daemons)
    time0_ns: int  # log time of tick 0
    tick_hz: int


@dataclass(frozen=True)
class ProcessLog:
    """One process's files of a run, in writing order, with their metadata."""

    process: str
    files: tuple[Path, ...]
    metadata: dict[str, dict[str, str]]
    overrides: tuple[str, ...] = ()  # `--set` on top of the recorded config (a what-if replay)

    @property
    def config(self) -> Robot3Config:
        return run_config(self.metadata, str(self.files[0]), self.overrides)

    @property
    def clock(self) -> RunClock:
        clock = self.metadata.get("robot3.clock")
        if not clock:
            raise ReplayError(f"{self.files[0]}: no robot3.clock metadata record")
        try:
            return RunClock(clock["source"], int(clock["time0_ns"]), int(clock["tick_hz"]))
        except (KeyError, ValueError) as exc:
            raise ReplayError(f"{self.files[0]}: robot3.clock record is incomplete ({exc})") from None

    def in_file_order(self, topics: set[str]) -> Iterator[tuple[str, int, dict[str, Any]]]:
        """(topic, log time, decoded body) of the messages of `topics`, in the order they were
        written: one thread's records keep their order even where their times are equal."""
        for f in self.files:
            for m in iter_file(f):
                if m.topic in topics:
                    yield m.topic, m.log_time_ns, T.decode(T.BY_NAME[m.topic], m.data)

    def count(self, topic: str) -> int | None:
        """Messages of `topic` by the files' summaries (None when a file has none: cut short)."""
        from mcap.reader import make_reader

        total = 0
        for f in self.files:
            try:
                with f.open("rb") as stream:
                    summary = make_reader(stream).get_summary()
            except Exception:  # a damaged file: the mcap reader raises plain errors
                return None
            if summary is None or summary.statistics is None:
                return None
            ids = [c.id for c in summary.channels.values() if c.topic == topic]
            total += sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)
        return total

    def messages(self, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
        """(log time, decoded body) of every message of `topic`, file after file (each file is
        in log-time order per topic)."""
        spec = T.BY_NAME[topic]
        for f in self.files:
            for m in iter_file(f):
                if m.topic == topic:
                    yield m.log_time_ns, T.decode(spec, m.data)


def open_process(run: str | Path, process: str, overrides: Sequence[str] = ()) -> ProcessLog:
    """The files of `process` in the run directory `run` (or `run` itself if it is that file)."""
    try:
        groups = files_by_process(run)
    except LogError as exc:
        raise ReplayError(str(exc)) from None
    files = groups.get(process)
    if not files:
        raise ReplayError(f"{run}: no {process}.mcap in this run (found: {', '.join(groups) or 'nothing'})")
    # within a file the last record of a name wins: the LLC's clock once it started
    return ProcessLog(process, tuple(files), read_metadata(files), tuple(overrides))


def run_config(metadata: dict[str, dict[str, str]], where: str,
               overrides: Sequence[str] = ()) -> Robot3Config:
    """The run's resolved config, rebuilt and checked to round-trip to the recorded JSON (a
    field that came back different would make the replay a different controller), then with
    `overrides` (`--set a.b=c`) applied and validated as the loader does for a file."""
    from config.loader import apply_override, build, parse_override

    text = metadata.get("robot3.config", {}).get("json")
    if not text:
        raise ReplayError(f"{where}: no robot3.config metadata record (the run's config)")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ReplayError(f"{where}: robot3.config is not JSON: {exc}") from None
    cfg = build(Robot3Config, data, f"{where} (robot3.config)")
    # JSON has no tuples: compare both through JSON
    back = json.loads(json.dumps(asdict(cfg), sort_keys=True))
    if back != data:
        key = _first_difference(data, back) or "(top)"
        raise ReplayError(f"{where}: the recorded config does not rebuild the same ({key} differs)")
    if not overrides:
        return cfg
    for item in overrides:
        source = f"{where} (--set {item})"
        path, value = parse_override(item, source)
        apply_override(data, path, value, source)
    return build(Robot3Config, data, f"{where} (robot3.config with --set)")


def _first_difference(a: Any, b: Any, key: str = "") -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            found = _first_difference(a.get(k), b.get(k), f"{key}.{k}" if key else k)
            if found:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            found = _first_difference(x, y, f"{key}.{i}")
            if found:
                return found
        return None
    return None if a == b else key


class ScriptedTransport(Transport):
    """A port whose incoming bytes are whatever the replay feeds it, and whose outgoing bytes
    are kept (whole frames: the link writers write frames, never a part of one unless the
    port refuses bytes, which this one never does)."""

    def __init__(self, name: str = "replay") -> None:
        super().__init__(name)
        self._incoming = bytearray()
        self._outgoing = bytearray()

    def feed(self, data: bytes) -> None:
        self._incoming += data

    def take_frames(self) -> list[bytes]:
        """What was written since the last call, split into frames (delimiter included)."""
        data, self._outgoing = bytes(self._outgoing), bytearray()
        parts = data.split(b"\x00")
        tail = parts.pop()
        if tail:
            self._outgoing += tail
        return [p + b"\x00" for p in parts if p]

    def _write(self, data: Buffer) -> int:
        self._outgoing += bytes(data)
        return len(data)

    def _read(self, max_bytes: int) -> bytes:
        out = bytes(self._incoming[:max_bytes])
        del self._incoming[:max_bytes]
        return out

    def _close(self) -> None:
        pass


# ---- comparing frames ------------------------------------------------------------------------------
FIRST_DIFFERENCES = 10  # differences listed; all are counted


def decode_wire(raw: bytes) -> Message | None:
    """The message of one frame's wire bytes, or None (damaged, or authenticated: then only the
    bytes are compared)."""
    from protocol.codec import decode_frame, decode_message

    try:
        return decode_message(decode_frame(raw))
    except Exception:  # the codec's DecodeError family, and anything a damaged frame raises
        return None


def first_field_difference(a: Message, b: Message,
                           ignore: tuple[str, ...] = ()) -> tuple[str, Any, Any] | None:
    """(field, recorded, replayed) of the first field that differs, `ignore` aside; a list
    field names its first differing element."""
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if x == y or f.name in ignore:
            continue
        if isinstance(x, tuple) and isinstance(y, tuple) and len(x) == len(y):
            i = next(i for i, (u, v) in enumerate(zip(x, y, strict=True)) if u != v)
            return f"{f.name}[{i}]", _plain(x[i]), _plain(y[i])
        return f.name, _plain(x), _plain(y)
    return None


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, bytes):
        return value.hex()
    return value


def _name(msg: Message | None, raw: bytes | None) -> str:
    if raw is None:
        return "-"
    return "?" if msg is None else msg.NAME


@dataclass
class FrameComparison:
    """Recorded against replayed frames, period by period, by message rather than by bytes:
    a frame whose message is equal but whose header (seq, credit, ack) is not counts as a
    `header_differences` (a header follows from the frames before it: a symptom, whose cause
    is reported where it started), one that differs only in HELLO's `session_id` as a
    `session_id_differences`. Everything else is a `differences`, listed up to
    FIRST_DIFFERENCES with its period, position, both message names and its first differing
    field."""

    periods_compared: int = 0
    periods_differing: int = 0
    frames_compared: int = 0
    differences: int = 0
    header_differences: int = 0
    session_id_differences: int = 0
    first: list[dict[str, Any]] = field(default_factory=list)

    def compare(self, period: int, recorded: list[bytes], replayed: list[bytes]) -> None:
        self.periods_compared += 1
        differing = False
        for i in range(max(len(recorded), len(replayed))):
            rec = recorded[i] if i < len(recorded) else None
            rep = replayed[i] if i < len(replayed) else None
            self.frames_compared += 1
            if rec == rep:
                continue
            a = decode_wire(rec) if rec is not None else None
            b = decode_wire(rep) if rep is not None else None
            where: tuple[str, Any, Any] | None = None
            if a is not None and b is not None and type(a) is type(b):
                where = first_field_difference(a, b, ("session_id",))
                if where is None:
                    if first_field_difference(a, b) is None:
                        self.header_differences += 1
                    else:
                        self.session_id_differences += 1
                    continue
            differing = True
            self.differences += 1
            if len(self.first) < FIRST_DIFFERENCES:
                entry: dict[str, Any] = {"period": period, "frame": i, "recorded": _name(a, rec),
                                         "replayed": _name(b, rep)}
                if where is not None:
                    entry.update(field=where[0], recorded_value=where[1], replayed_value=where[2])
                self.first.append(entry)
        if differing:
            self.periods_differing += 1

    def as_dict(self) -> dict[str, Any]:
        return {"periods_compared": self.periods_compared, "periods_differing": self.periods_differing,
                "frames_compared": self.frames_compared, "differences": self.differences,
                "header_differences": self.header_differences,
                "session_id_differences": self.session_id_differences, "first_differences": self.first}
