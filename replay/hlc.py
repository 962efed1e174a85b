"""`robot3 replay RUN --into hlc`: feed a run's sensor stream to a fresh HLC, compare its decisions.

A fresh HLC — the daemon's shell and node (`HlcDaemon`, `HlcNode`; the run's config, its
scenario) — gets the frames the recorded HLC received (`/hlc/link` direction 0, raw bytes)
through a scripted port, on the one timeline's virtual clock (`timeline.driver`), and is
stepped at each of the recorded steps as the lockstep steps it (`Timeline.hlc_step`). What
it writes is split into frames and compared, step by step, with what the recorded HLC sent
(`/hlc/link` direction 1).

Which step took a received frame: the HLC logs from one thread, in order, every frame it
decoded, the frames each step sent, then that step's `/hlc/state`. So in the file, a state
record closes its step: the frames logged before it (since the previous one) are the ones
the step took and sent. That holds for lockstep and realtime runs alike, where log times
would need the realtime loop's own rules to be read back.

A teleop run (scenario `teleop`) was driven by commands that are not in the sensor stream: its
`/hlc/cmd_vel` records say which command the pilot took in which step, and the replay offers
each to the fresh HLC's teleop input (source "replay") just before that step, so its pilot takes
it at the same period and the limiter's timeout runs as it ran.

What is compared: the decoded messages (type and fields), not the bytes. The HLC's session
id is random per start of a realtime run; the replay takes it from the first HELLO the run
sent (the lockstep's fixed `HLC_SESSION_ID` when there is none), so normally even the HELLO
matches. A HELLO differing only in `session_id` is counted apart (`session_id_differences`),
and so are frames whose message matches but whose header (seq, credit, ack) does not
(`header_differences`): a header follows from the frames before it, so it is a symptom, and
a decision difference would already have been reported where it started. The comparison
goes on after a difference, step by step: it tells how long the decisions stay apart.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from config.schema import Robot3Config
from hlc.command import VelocityCommand
from protocol import catalog as cat
from replay.run import (
    FrameComparison,
    ProcessLog,
    ReplayError,
    RunClock,
    ScriptedTransport,
    decode_wire,
)
from timeline.driver import Schedule

if TYPE_CHECKING:
    from hlc.scenarios import Scenario

NS = 1_000_000_000
BeforeStep = Callable[[int, "HlcStep"], bool]  # (index, step) -> False to stop
Progress = Callable[[int, int | None], None]


@dataclass
class HlcStep:
    period: int
    time_ns: int  # log time of the step
    received: list[bytes] = field(default_factory=list)
    sent: list[bytes] = field(default_factory=list)
    taken: VelocityCommand | None = None  # the teleop command the step's pilot took (/hlc/cmd_vel)


@dataclass
class HlcRecording:
    cfg: Robot3Config
    clock: RunClock
    scenario: str
    steps: list[HlcStep]
    session_id: int | None  # from the first HELLO the run sent

    @property
    def duration_s(self) -> float:
        return (self.steps[-1].time_ns - self.clock.time0_ns) / NS if self.steps else 0.0


def load_hlc(log: ProcessLog) -> HlcRecording:
    """The recorded steps of the HLC (frames after the last state record were never stepped)."""
    cfg, clock = log.config, log.clock
    from hlc.teleop.record import CMD_VEL_RECORD, taken_command
    from mcaplog import topics as T
    from mcaplog.reader import iter_file

    link, state, cmd_vel = T.BY_NAME["/hlc/link"], T.BY_NAME["/hlc/state"], T.BY_NAME[CMD_VEL_RECORD]
    steps: list[HlcStep] = []
    current = HlcStep(-1, 0)
    scenario = ""
    session_id: int | None = None
    for f in log.files:
        for m in iter_file(f):
            if m.topic == "/hlc/link":
                body = T.decode(link, m.data)
                raw = bytes(body["raw"])
                if body["direction"] == 0:
                    current.received.append(raw)
                else:
                    current.sent.append(raw)
                    if session_id is None:
                        hello = decode_wire(raw)
                        if isinstance(hello, cat.Hello):
                            session_id = hello.session_id
            elif m.topic == CMD_VEL_RECORD:
                current.taken = taken_command(T.decode(cmd_vel, m.data))
            elif m.topic == "/hlc/state":
                body = T.decode(state, m.data)
                scenario = scenario or str(body["scenario"])
                current.period, current.time_ns = int(body["period"]), m.log_time_ns
                steps.append(current)
                current = HlcStep(-1, 0)
    if not steps:
        raise ReplayError(f"{log.files[0]}: no /hlc/state records: the HLC never stepped, or this "
                          "is not an HLC log")
    return HlcRecording(cfg, clock, scenario, steps, session_id)


@dataclass
class HlcComparison(FrameComparison):
    steps_before_start: int = 0

    def as_dict(self) -> dict[str, Any]:
        out = super().as_dict()
        out["steps_compared"] = out.pop("periods_compared")
        out["steps_differing"] = out.pop("periods_differing")
        return {**out, "steps_before_start": self.steps_before_start}


class HlcSchedule(Schedule):
    """The timeline's schedule of an HLC-only replay: each recorded step at its time (given to
    `Timeline.hlc_step`), fed the frames the recorded HLC had read before it."""

    def __init__(self, transport: ScriptedTransport) -> None:
        self.transport = transport
        self.step: HlcStep | None = None

    def hlc_feed(self, period: int) -> None:
        if self.step is not None and self.step.received:
            self.transport.feed(b"".join(self.step.received))


class HlcReplay:
    """One fresh HLC — the daemon's shell and node — fed a recording's steps on the one
    timeline (`step`)."""

    def __init__(self, rec: HlcRecording, scenario: Scenario) -> None:
        from hlc.daemon import HlcDaemon
        from llc.clock import VirtualTime
        from protocol.session import LOCKSTEP_HLC_SESSION_ID as HLC_SESSION_ID
        from timeline.driver import Timeline

        self.rec = rec
        self.vt = VirtualTime()
        self.transport = ScriptedTransport("replay-hlc")
        sid = HLC_SESSION_ID if rec.session_id is None else rec.session_id
        self.hlc = HlcDaemon(rec.cfg, self.transport, scenario, session_id=sid, time_ns=self.vt)
        self.schedule = HlcSchedule(self.transport)
        self.timeline = Timeline(self.vt, self.schedule, hlc=self.hlc)
        self.teleop = getattr(scenario, "teleop", None)  # a teleop scenario's input, fed the run's commands

    def step(self, step: HlcStep) -> list[bytes]:
        if step.taken is not None and self.teleop is not None:
            self.teleop.offer(step.taken, (step.time_ns - self.rec.clock.time0_ns) / NS, "replay")
        self.schedule.step = step
        self.timeline.hlc_step(step.period, step.time_ns - self.rec.clock.time0_ns)
        return self.transport.take_frames()


def replay_hlc(rec: HlcRecording, scenario: Scenario, *, start_s: float | None = None,
               until_s: float | None = None, before: BeforeStep | None = None,
               progress: Progress | None = None) -> tuple[HlcComparison, bool]:
    """One pass over the recording; (comparison, ended early). Steps before `start_s` (seconds
    from the HLC's clock zero) are run to rebuild the session and the scenario's state, not
    compared and not handed to `before`; the pass ends at `until_s`. `before(i, step)` runs
    ahead of each compared step (pacing, pause, quit: False ends the pass)."""
    replay = HlcReplay(rec, scenario)
    out = HlcComparison()
    t0 = rec.clock.time0_ns
    start = None if start_s is None else t0 + round(start_s * NS)
    until = None if until_s is None else t0 + round(until_s * NS)
    window = [s for s in rec.steps if until is None or s.time_ns < until]
    total = len(window)
    for i, step in enumerate(window):
        if start is not None and step.time_ns < start:
            replay.step(step)
            out.steps_before_start += 1
            continue
        if before is not None and not before(i, step):
            return out, True
        out.compare(step.period, step.sent, replay.step(step))
        if progress is not None:
            progress(i + 1, total)
    return out, False


def report(rec: HlcRecording, run: str, comparison: HlcComparison, *, passes: int,
           stopped: bool) -> dict[str, Any]:
    return {"run": run, "into": "hlc", "source": rec.clock.source, "scenario": rec.scenario,
            "steps_recorded": len(rec.steps), "duration_s": round(rec.duration_s, 6),
            "session_id": rec.session_id, "passes": passes, "stopped": stopped,
            **comparison.as_dict()}
