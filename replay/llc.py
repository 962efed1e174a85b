"""`robot3 replay RUN --into llc`: re-run the LLC on a run's recorded inputs, tick by tick.

Two checks run side by side on the virtual clock, each a fresh scheduler on the run's own
config fed the recorded analog samples (`hal.replay.ReplayHal`):

- **link**: a fresh LLC — the daemon's own link shell and node (`llc.daemon.LlcLink`,
  `llc.node.LlcNode`) over its real-time core (`llc.core.LlcCore`: the law built from the run's
  resolved config and valve curves) — run by the one period timeline (`timeline.driver`) with
  the recording as its schedule (`RecordedSchedule`): each hand-off to the node the run logged
  (`/llc/takes`: every period boundary and every arrival of command frames, with the tick from
  which what it published was seen) is repeated at that tick, fed the command frames the run's
  LLC read before it (`/llc/link` direction 0, raw bytes, bad ones too, so the decoder sees
  what the recorded one saw). A position-mode run replays as exactly as an open-loop one.
- **duties**: the scheduler alone, its law returning the duty `/llc/joints` says was
  commanded per joint and frame (`RecordedDuty`). It needs no link at all.

Each replayed tick's valve mask is compared with `/llc/ticks`. A difference in both checks is
the scheduler's (pulse scheme, slot table, HAL samples); one only in the link check is the
link's or the node's (which frames, when, and what the session made of them). The link check
also compares what the replayed LLC sent with `/llc/link` direction 1, period by period
(`FrameComparison`: sensor frames carry the fed samples, so this is where a wrong sample
shows; the open-loop law never reads them). Only valve differences and commanded-duty
differences count towards the exit status: a real-time run's LLC_STATUS reports its real
lateness, which no virtual clock reproduces.

Logs from before `/llc/takes` (no such topic): each period's frames are taken at its boundary,
the boundary being found from the frames' log times (`boundary_of`), as replays did then.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from config.schema import Robot3Config
from hal.replay import ReplayHal
from llc.control.valve_curve import ValveCurveError, ValveCurves
from llc.frames import DISABLED, FrameRecord
from llc.laws import Duty
from mcaplog.skips import recorded_skips
from replay.run import FrameComparison, ProcessLog, ReplayError, RunClock, ScriptedTransport
from timeline.driver import HandOff, Schedule

FIRST_DIFFERENCES = 10  # differences listed per check; all are counted
Progress = Callable[[int, int | None], None]


@dataclass
class RecordedTake:
    """One hand-off to the recorded LLC's node: at `tick`, as `period`, the frames it read
    before it."""

    tick: int
    kind: str  # "boundary" or "arrival"
    received: list[bytes]
    period: int = 0
    sensor: int | None = None  # the sensor frame whose pots it read (None: the newest sent)
    valves_stopped: bool | None = None  # the scheduler's stop in force from `tick` (None: not logged)


@dataclass
class RecordedFrame:
    """One scheduler frame of the recording and the hand-offs of its period."""

    period: int
    first_tick: int
    masks: list[int]
    adc_channel: list[int]
    adc_raw: list[int]
    adc_tick: list[int]
    takes: list[RecordedTake]
    duty: list[int] | None  # by valve, as the scheduler records it (DISABLED = off); None: no record
    sent: list[bytes] = field(default_factory=list)  # what the LLC sent in this period


@dataclass(frozen=True)
class MaskDifference:
    tick: int
    recorded: int
    replayed: int

    @property
    def valves(self) -> list[int]:
        diff, out, v = self.recorded ^ self.replayed, [], 0
        while diff:
            if diff & 1:
                out.append(v)
            diff >>= 1
            v += 1
        return out


@dataclass
class Check:
    name: str
    ticks_compared: int = 0
    ticks_differing: int = 0
    frames_compared: int = 0
    frames_differing: int = 0
    duty_frames_differing: int = 0  # frames whose commanded duties differ from /llc/joints
    first: list[MaskDifference] = field(default_factory=list)

    def compare(self, first_tick: int, recorded: Sequence[int], replayed: Sequence[int]) -> None:
        self.frames_compared += 1
        self.ticks_compared += len(recorded)
        if list(recorded) == list(replayed):
            return
        self.frames_differing += 1
        for i, (a, b) in enumerate(zip(recorded, replayed, strict=True)):
            if a != b:
                self.ticks_differing += 1
                if len(self.first) < FIRST_DIFFERENCES:
                    self.first.append(MaskDifference(first_tick + i, a, b))

    def as_dict(self, valve_names: dict[int, str]) -> dict[str, Any]:
        return {
            "ticks_compared": self.ticks_compared, "ticks_differing": self.ticks_differing,
            "frames_compared": self.frames_compared, "frames_differing": self.frames_differing,
            "duty_frames_differing": self.duty_frames_differing,
            "first_differences": [
                {"tick": d.tick, "recorded": f"{d.recorded:#014x}", "replayed": f"{d.replayed:#014x}",
                 "valves": d.valves, "valve_names": [valve_names.get(v, f"valve {v}") for v in d.valves]}
                for d in self.first
            ],
        }


class RecordedDuty:
    """A `ControlLaw` that commands what the recording says was commanded, frame by frame."""

    def __init__(self, valve_of_joint: Sequence[tuple[int, int]]) -> None:
        self.valve_of_joint = tuple(valve_of_joint)
        self._current: tuple[Duty, ...] = (None,) * len(self.valve_of_joint)

    def set_frame(self, duty_by_valve: Sequence[int]) -> None:
        out: list[Duty] = []
        for ext, flex in self.valve_of_joint:
            e, f = duty_by_valve[ext], duty_by_valve[flex]
            out.append(None if e == DISABLED or f == DISABLED else (float(e), float(f)))
        self._current = tuple(out)

    def duty(self, joint: int, tick: int, period: int, raw: Sequence[int]) -> Duty:
        return self._current[joint]


def boundary_of(t_ns: int, time0_ns: int, period_ns: int, grace_ns: int) -> int:
    """The period boundary that processed a command frame the LLC logged at `t_ns`: the one
    it was read at or just after (within `grace_ns`, the boundary pass), else the next."""
    since = t_ns - time0_ns
    boundary, late = divmod(since, period_ns)
    return max(0, boundary if late <= grace_ns else boundary + 1)


def recorded_takes(log: ProcessLog, ticks_per_period: int
                   ) -> tuple[dict[int, list[RecordedTake]], dict[int, list[bytes]]] | None:
    """The hand-offs at the ticks of each period's range (a late link thread's boundary of
    period p may fall in p + 1's ticks, a lagging tick thread's in p - 1's) and the frames
    sent in each period (from its boundary to the next), by the order the link thread logged
    them in; None for a log without `/llc/takes`."""
    takes: dict[int, list[RecordedTake]] = {}
    sent: dict[int, list[bytes]] = {}
    read: list[bytes] = []
    period = 0
    seen = False
    for topic, _, body in log.in_file_order({"/llc/link", "/llc/takes"}):
        if topic == "/llc/takes":
            seen = True
            if body["kind"] == "boundary":
                period = int(body["period"])
            sensor = int(body.get("sensor", -1))  # (not logged before the tick adopted hand-offs)
            stopped = body.get("valves_stopped")
            take = RecordedTake(int(body["tick"]), str(body["kind"]), read, int(body["period"]),
                                None if sensor < 0 else sensor, None if stopped is None else bool(stopped))
            takes.setdefault(take.tick // ticks_per_period, []).append(take)
            read = []
        elif body["direction"] == 0:
            read.append(bytes(body["raw"]))
        else:
            sent.setdefault(period, []).append(bytes(body["raw"]))
    return (takes, sent) if seen else None


def recorded_frames(log: ProcessLog, cfg: Robot3Config, clock: RunClock,
                    grace_ns: int = 0) -> Iterator[RecordedFrame]:
    """The recording frame by frame, from tick 0; a gap in `/llc/ticks` is refused (its samples
    are gone, and every tick after it would be fed made-up ones)."""
    n = cfg.llc.ticks_per_period
    period_ns = n * 1_000_000_000 // clock.tick_hz
    joints = iter(log.messages("/llc/joints"))
    pending_joint: tuple[int, dict[str, Any]] | None = next(joints, None)
    by_take = recorded_takes(log, n)
    link = iter(log.messages("/llc/link") if by_take is None else ())
    pending_link = next(link, None)

    def period_of(t_ns: int, direction: int) -> int:
        if direction == 0:
            return boundary_of(t_ns, clock.time0_ns, period_ns, grace_ns)
        return (t_ns - clock.time0_ns) // period_ns  # sent while the period ran

    valves = [(j.extensor_valve, j.flexor_valve) for j in cfg.robot.joints]
    for period, (_, ticks) in enumerate(log.messages("/llc/ticks")):
        first = int(ticks["first_tick"])
        if first != period * n:
            have = "starts" if period == 0 else "continues"
            raise ReplayError(f"/llc/ticks {have} at tick {first}, expected {period * n}: the recording "
                              f"misses frame {period} (dropped by the log, or the run was cut)")
        received: list[bytes] = []
        sent: list[bytes] = []
        # one thread logged them all, in time order: a frame of a later period ends this one's
        while pending_link is not None and period_of(pending_link[0], pending_link[1]["direction"]) <= period:
            (received if pending_link[1]["direction"] == 0 else sent).append(bytes(pending_link[1]["raw"]))
            pending_link = next(link, None)
        if by_take is None:
            takes = [RecordedTake(first, "boundary", received, period)]
        else:
            takes, sent = by_take[0].get(period, []), by_take[1].get(period, [])
        while pending_joint is not None and pending_joint[1]["first_tick"] < first:
            pending_joint = next(joints, None)
        duty = None
        if pending_joint is not None and pending_joint[1]["first_tick"] == first:
            body = pending_joint[1]
            duty = [DISABLED] * cfg.robot.valves
            for (ext, flex), e, f in zip(valves, body["duty_extensor"], body["duty_flexor"], strict=True):
                duty[ext], duty[flex] = int(e), int(f)
        yield RecordedFrame(period, first, list(ticks["valve_mask"]), list(ticks["adc_channel"]),
                            list(ticks["adc_raw"]), list(ticks["adc_tick"]), takes, duty, sent)


class _Capture:
    """The frame a loop just completed, detached (the scheduler reuses its records)."""

    def __init__(self) -> None:
        self.masks: list[int] = []
        self.duty: list[int] = []

    def __call__(self, rec: FrameRecord) -> None:
        self.masks = list(rec.valve_mask)
        self.duty = list(rec.duty)


class RecordedSchedule(Schedule):
    """The timeline's schedule from the recording: the period's hand-offs at their ticks, each
    fed the frames the recorded LLC had read before it."""

    def __init__(self, hal: ReplayHal, transport: ScriptedTransport) -> None:
        self.hal, self.transport = hal, transport
        self.frame: RecordedFrame | None = None
        self._unfed: list[RecordedTake] = []  # the frame's takes not yet fed, in order
        self.fed = 0

    def begin(self, period: int) -> None:
        frame = self.frame
        assert frame is not None and frame.period == period
        self._unfed = list(frame.takes)
        self.hal.load_frame(frame.first_tick, frame.adc_channel, frame.adc_raw, frame.adc_tick)

    def hand_offs(self, period: int) -> list[HandOff]:
        assert self.frame is not None
        return [HandOff(t.tick, t.kind, t.period, t.sensor) for t in self.frame.takes]

    def feed(self, hand_off: HandOff) -> None:
        for i, take in enumerate(self._unfed):
            if (take.tick, take.kind, take.period, take.sensor) == hand_off:
                del self._unfed[i]  # the next one alike is the next take
                self.transport.feed(b"".join(take.received))
                self.fed += len(take.received)
                return


class LlcReplay:
    """Both checks' controllers, stepped one recorded frame at a time (`step`)."""

    def __init__(self, cfg: Robot3Config, clock: RunClock, curves: ValveCurves | None = None,
                 stalls: dict[int, int] | None = None) -> None:
        """`stalls`: the run's skipped ticks ({first tick: ticks}, its /llc/events), repeated."""
        from llc.clock import StallingVirtualClock, VirtualTime
        from llc.core import LlcCore
        from llc.daemon import LlcLink
        from llc.rtclock import RealTimeClock
        from llc.runner import TickLoop
        from llc.scheduler import TickScheduler
        from protocol.session import LOCKSTEP_LLC_SESSION_ID as LLC_SESSION_ID
        from timeline.driver import Timeline

        self.cfg = cfg
        self.n = cfg.llc.ticks_per_period
        self.tick_ns = 1_000_000_000 // clock.tick_hz
        self.hal = ReplayHal.from_config(cfg)
        # as `llc.daemon` builds the LLC, on the valve curves the run used (its attachment)
        stalls = stalls or {}
        run_clock = StallingVirtualClock(cfg.llc.tick_hz, clock.time0_ns, stalls)
        core = LlcCore.build(cfg, self.hal, run_clock, curves)
        self.law, self.scheduler, self.loop, self.slot = core.law, core.scheduler, core.loop, core.sensor_slot
        self.vt = VirtualTime()
        self.transport = ScriptedTransport("replay-llc")
        # as in the lockstep: the link's own clock is read only by its thread loop, never run here
        self.link = LlcLink(cfg, self.transport, core, RealTimeClock(cfg.llc.tick_hz),
                            session_id=LLC_SESSION_ID, time_ns=self.vt)
        self.schedule = RecordedSchedule(self.hal, self.transport)
        self._got, self._got_duty = _Capture(), _Capture()
        self.timeline = Timeline(self.vt, self.schedule, llc=self.link, loop=self.loop, consume=self._got)
        self.duty_law = RecordedDuty(self.scheduler.valve_of_joint)
        self.duty_scheduler = TickScheduler.from_config(cfg, self.duty_law)
        self.duty_hal = ReplayHal.from_config(cfg)
        self.duty_loop = TickLoop(self.duty_scheduler, self.duty_hal,
                                  StallingVirtualClock(cfg.llc.tick_hz, clock.time0_ns, stalls),
                                  late_skip_ticks=cfg.llc.late_skip_ticks)
        self.link_check = Check("link")
        self.duty_check = Check("duties")
        self.frames_without_duties = 0
        self.sent = FrameComparison()  # what the replayed LLC sent against what the run's did
        self.hal.open(self.loop.clock)
        self.duty_hal.open(self.duty_loop.clock)

    @property
    def command_frames_fed(self) -> int:
        return self.schedule.fed

    def close(self) -> None:
        self.hal.close()
        self.duty_hal.close()

    def step(self, frame: RecordedFrame) -> None:
        self.schedule.frame = frame
        self.timeline.run_period(frame.period)
        self.sent.compare(frame.period, frame.sent, self.transport.take_frames())
        self.link_check.compare(frame.first_tick, frame.masks, self._got.masks)
        if frame.duty is not None and self._got.duty != frame.duty:
            self.link_check.duty_frames_differing += 1

        if frame.duty is None:
            self.frames_without_duties += 1
            self.duty_law.set_frame([DISABLED] * self.cfg.robot.valves)
        else:
            self.duty_law.set_frame(frame.duty)
        self.duty_hal.load_frame(frame.first_tick, frame.adc_channel, frame.adc_raw, frame.adc_tick)
        self._run_duties(frame)
        if frame.duty is not None:  # without the record this check has nothing to go on
            self.duty_check.compare(frame.first_tick, frame.masks, self._got_duty.masks)
            if self._got_duty.duty != frame.duty:
                self.duty_check.duty_frames_differing += 1


    def _run_duties(self, frame: RecordedFrame) -> None:
        """The duties check's frame: its scheduler stopped and re-armed at the ticks the run's
        was (a stop is the scheduler's input as much as a duty is)."""
        loop, scheduler = self.duty_loop, self.duty_scheduler
        end = frame.first_tick + self.n
        for take in frame.takes:
            if take.valves_stopped is None or take.valves_stopped == scheduler.estop_requested:
                continue
            if take.tick > loop.next_tick:
                loop.run(min(take.tick, end) - loop.next_tick, consume=self._got_duty)
            if take.valves_stopped:
                scheduler.estop()
            else:
                scheduler.release()
        loop.run(end - loop.next_tick, consume=self._got_duty)


def recorded_curves(log: ProcessLog, cfg: Robot3Config) -> ValveCurves:
    """The valve curves the run's LLC used: its `valve_curves.json` attachment, or Eq. (21)
    for every valve when it has none (the LLC attaches them only when a valve has a table, so
    the file `llc.valve_curves` named need not exist where the run is replayed)."""
    from llc.control.valve_curve import ATTACHMENT_NAME
    from mcaplog.reader import read_attachment

    data = read_attachment(log.files[:1], ATTACHMENT_NAME)
    if data is None:
        return ValveCurves(cfg.robot.valves)
    try:
        return ValveCurves.from_json(json.loads(data), cfg.robot.valves,
                                     f"{log.files[0]}: {ATTACHMENT_NAME}")
    except (ValueError, ValveCurveError) as exc:
        raise ReplayError(str(exc)) from None


def replay_llc(log: ProcessLog, progress: Progress | None = None,
               should_stop: Callable[[], bool] = lambda: False) -> dict[str, Any]:
    """Replay the whole recording; the report (see `robot3 replay --into llc --json`)."""
    from mcaplog.runs import valve_owners

    cfg, clock = log.config, log.clock
    if clock.tick_hz != cfg.llc.tick_hz:
        raise ReplayError(f"{log.files[0]}: the clock record says {clock.tick_hz} Hz, the config "
                          f"{cfg.llc.tick_hz} Hz")
    total = log.count("/llc/ticks")
    # the ticks the run skipped in stalls (its events): the replayed loops skip them too
    stalls = recorded_skips(body.get("message", "") for _, body in log.messages("/llc/events"))
    replay = LlcReplay(cfg, clock, recorded_curves(log, cfg), stalls)
    periods = 0
    try:
        # a realtime link thread wakes at each boundary and again for the sensor frame: a frame
        # read before half-way to the sensor wake was read by the boundary's own pass
        grace = 0 if clock.source == "simulated" else replay.slot * replay.tick_ns // 2
        for frame in recorded_frames(log, cfg, clock, grace):
            if should_stop():
                break
            replay.step(frame)
            periods += 1
            if progress is not None:
                progress(periods, total)
    finally:
        replay.close()
    if periods == 0:
        raise ReplayError(f"{log.files[0]}: no /llc/ticks frames to replay")
    names = valve_owners(log.metadata)
    link, duty = replay.link_check, replay.duty_check
    return {
        "run": str(log.files[0].parent), "into": "llc", "source": clock.source,
        "pulse_scheme": cfg.llc.pulse_scheme, "tick_hz": cfg.llc.tick_hz, "periods": periods,
        "ticks_compared": link.ticks_compared,
        "command_frames_fed": replay.command_frames_fed,
        "ticks_skipped": sum(stalls.values()),  # in the run's stalls, skipped again here
        "frames_without_duties": replay.frames_without_duties,
        "link": {**link.as_dict(names), "sent": replay.sent.as_dict()}, "duties": duty.as_dict(names),
        "differences": link.ticks_differing + duty.ticks_differing
                       + link.duty_frames_differing + duty.duty_frames_differing,
    }
