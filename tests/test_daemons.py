"""The LLC and HLC daemons (llc/daemon.py, hlc/daemon.py, `robot3 llc|hlc`, `robot3 sim` at
realtime speed). Assertions are about behaviour, never about speed: every wait is a poll with
a generous timeout."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

from config import Robot3Config, load_config
from config.dutyfile import DutyRow
from hal.null import NullHal
from hlc.daemon import HlcDaemon, SensorStats
from hlc.scenarios import Command, OpenLoopScenario, ValveSweepScenario, enable_all
from llc.clock import VirtualClock
from llc.control.commanded import CommandedLaw
from llc.daemon import LlcDaemon, SensorTap
from llc.laws import ConstantDuty, OpenLoopDuty
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from protocol import catalog as cat
from protocol.session import HlcSession, LinkState
from protocol.transport import FdTransport, Transport, set_raw
from protocol.writer import LinkWriter
from tests.conftest import RealTimeRun
from tests.marks import WALL_CLOCK_DAEMONS
from tools.cli import main

REPO = Path(__file__).resolve().parent.parent


def _cfg(*overrides: str) -> Robot3Config:
    return load_config(None, ["llc.hal=null", *overrides])


def _until(condition: Callable[[], bool], timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


# ---- (a) the law, the tap, the writer: units -----------------------------------------------

def test_link_duty_law_maps_duty_cycles_to_joints_by_the_configs_valves() -> None:
    cfg = _cfg()
    law = OpenLoopDuty.from_config(cfg)
    duties = [v % 101 for v in range(cfg.robot.valves)]
    open_loop = [True] * len(cfg.robot.joints)
    open_loop[3] = False
    law.publish(duties, open_loop)
    for j, joint in enumerate(cfg.robot.joints):
        got = law.duty(j, 0, 0, [])
        if j == 3:
            assert got is None  # not in open-loop mode: disabled
        else:
            assert got == (float(duties[joint.extensor_valve]), float(duties[joint.flexor_valve]))
    law.publish(None, open_loop)  # enabled but no DUTY_CYCLES yet: 0/0
    assert law.duty(0, 0, 0, []) == (0.0, 0.0)


def test_link_duty_law_is_disabled_when_safe_and_the_scheduler_drives_nothing() -> None:
    cfg = _cfg("llc.pulse_scheme=predicted")  # where 0 % would still pretension a valve
    law = OpenLoopDuty.from_config(cfg)
    law.publish([60] * cfg.robot.valves, [True] * len(cfg.robot.joints))
    sched = TickScheduler.from_config(cfg, law)
    hal = NullHal.from_config(cfg)
    clock = VirtualClock(cfg.llc.tick_hz)
    hal.open(clock)
    loop = TickLoop(sched, hal, clock)
    loop.run(300)
    assert sched.output != 0
    law.publish_safe()
    assert law.safe and all(law.duty(j, 0, 0, []) is None for j in range(len(cfg.robot.joints)))
    masks: list[int] = []
    for _ in range(3):  # within one period every joint's law has run again: all valves off
        loop.run(100)
        masks.append(sched.output | hal.last_mask)
    assert masks[-1] == 0 and masks[-2] == 0


def test_the_slot_hook_hands_over_each_frames_counts_once_per_frame() -> None:
    cfg = _cfg()
    sched = TickScheduler.from_config(cfg, ConstantDuty.uniform(24, 10, 10))
    last = max(s for s in range(sched.n) if sched.channels(s))
    tap = SensorTap(sched.raw, last, capacity=2)
    hal = NullHal.from_config(cfg)
    clock = VirtualClock(cfg.llc.tick_hz)
    hal.open(clock)
    loop = TickLoop(sched, hal, clock, on_slot=(last, tap))
    loop.run(3 * sched.n)
    assert tap.pushed == 3 and tap.dropped == 1  # capacity 2: the oldest went
    frames = []
    while (item := tap.pop()) is not None:
        frames.append(item)
    assert [t for t, _ in frames] == [100, 200]
    assert all(counts == (2048,) * 42 for _, counts in frames)
    assert tap.dropped == 1 and tap.pending == 0
    with pytest.raises(ValueError):
        TickLoop(sched, hal, clock, on_slot=(sched.n, tap))


class _Tight(Transport):
    """Accepts at most `room` bytes per write."""

    def __init__(self, room: int) -> None:
        super().__init__("tight")
        self.room = room
        self.wire = bytearray()

    def _write(self, data: bytes | bytearray | memoryview) -> int:
        n = min(self.room, len(data))
        self.wire += bytes(data[:n])
        return n

    def _read(self, max_bytes: int) -> bytes:
        return b""

    def _close(self) -> None:
        pass


def test_the_writer_finishes_started_frames_and_never_reorders_for_urgent_ones() -> None:
    t = _Tight(room=3)
    w = LinkWriter(t)
    w.send(b"AAAAA\x00")
    assert bytes(t.wire) == b"AAA" and w.short_writes == 1 and w.pending_bytes == 3
    t.room = 0
    w.send(b"BBBB\x00")  # waits behind the partial A
    t.room = 1000
    w.send_urgent(b"SS\x00")  # the room is back: A is finished, then B, then S, in order
    assert bytes(t.wire) == b"AAAAA\x00BBBB\x00SS\x00" and w.frames_dropped == 0
    t2 = _Tight(room=0)
    w2 = LinkWriter(t2)
    w2.send(b"XX\x00")
    w2.send(b"YY\x00")
    w2.send_urgent(b"SS\x00")
    assert w2.frames_dropped == 2 and w2.pending_bytes == 3
    t2.room = 100
    w2.flush()
    assert bytes(t2.wire) == b"SS\x00"


def test_hlc_sensor_stats_count_gaps_and_jitter() -> None:
    stats = SensorStats(8000, 100)
    period = 12_500_000
    for k, tick in enumerate((0, 100, 200, 400, 500)):  # frame 300 lost
        stats.arrived(tick, 1_000_000_000 + tick * 125_000 + (2_000 if k == 2 else 0))
    assert stats.received == 5 and stats.expected == 6
    assert stats.jitter_ns.max() == 2_000 and len(stats.jitter_ns) == 3
    stats.arrived(100, 0)
    assert stats.out_of_order == 1
    assert period == stats.period_ns


def test_scenarios_sweep_every_valve_and_play_duty_files() -> None:
    cfg = _cfg()
    sweep = ValveSweepScenario(cfg)
    first = sweep.commands(0, None)
    assert [type(m) for m in first] == [cat.DutyCycles]
    seen = [sweep.duty(p) for p in range(320)]
    assert min(min(d) for d in seen) == 0 and max(max(d) for d in seen) == 100
    assert len(set(seen[0])) > 10  # staggered
    rows = [DutyRow(2, (10,) * 48), DutyRow(5, (70,) * 48)]
    play = OpenLoopScenario(cfg, rows)

    def duty_at(period: int) -> int:
        message = play.commands(period, None)[0]
        assert isinstance(message, cat.DutyCycles)
        return message.duty[0]

    assert [duty_at(p) for p in range(7)] == [0, 0, 10, 10, 10, 70, 70]


def test_the_llc_answers_enable_gains_and_parameters_and_refuses_what_its_law_cannot_do() -> None:
    cfg = _cfg()
    a, b = _pty()
    try:
        daemon = LlcDaemon(cfg, a, NullHal.from_config(cfg))
        link = daemon.link
        commands = link.node.commands  # the node's transaction handler (llc/commands.py)
        ok = commands(cat.Enable(txn=1, joint_mask=0b101, mode=cat.MODE_OPEN_LOOP))
        assert isinstance(ok, cat.TxnResult) and ok.status == cat.STATUS_OK
        assert commands.open_loop[:3] == [True, False, True]
        position = commands(cat.Enable(txn=2, joint_mask=1, mode=cat.MODE_POSITION))
        assert isinstance(position, cat.TxnResult) and position.status == cat.STATUS_OK
        assert commands.modes[:3] == [cat.MODE_POSITION, cat.MODE_DISABLED, cat.MODE_OPEN_LOOP]
        gains = commands(cat.Gains(txn=3, joint=0, stiffness=1.0, damping=0.0, feedforward=0.0))
        assert isinstance(gains, cat.TxnResult) and gains.status == cat.STATUS_OK
        assert commands.gains[0] == (1.0, 0.0, 0.0) and commands.gains[1] == (0.0, 0.0, 0.0)
        everyone = commands(cat.Gains(txn=4, joint=cat.JOINT_ALL, stiffness=2.0, damping=0.5,
                                              feedforward=0.0))
        assert isinstance(everyone, cat.TxnResult) and all(g == (2.0, 0.5, 0.0) for g in commands.gains)
        too_stiff = commands(cat.Gains(txn=5, joint=0, stiffness=1e5, damping=0.0, feedforward=0.0))
        assert isinstance(too_stiff, cat.TxnResult) and too_stiff.status == cat.STATUS_OUT_OF_RANGE
        param = commands(cat.ParamSet(txn=6, param_id=1, value=0.0))
        assert isinstance(param, cat.TxnResult) and param.status == cat.STATUS_UNKNOWN_PARAM
        # the lead compensation and the coactivation, per joint (llc/params.py)
        lead = commands(cat.ParamSet(txn=9, param_id=0x0102, value=1.0))
        assert isinstance(lead, cat.TxnResult) and lead.status == cat.STATUS_OK
        assert isinstance(daemon.law, CommandedLaw) and daemon.law.lead is not None
        # staged with the rest of the hand-off: the law has it once the tick adopts the commit,
        # and PARAM_GET answers it before then too
        assert not daemon.law.lead.enabled(2)
        read = commands(cat.ParamGet(txn=10, param_id=0x0102))
        assert isinstance(read, cat.ParamValue) and read.value == 1.0 and read.status == cat.STATUS_OK
        link.node.commits.commit()
        daemon.scheduler.take_hand_offs(0)
        assert daemon.law.lead.enabled(2) and not daemon.law.lead.enabled(1)
        coact = commands(cat.ParamSet(txn=11, param_id=0x0205, value=25.0))
        assert isinstance(coact, cat.TxnResult) and coact.status == cat.STATUS_OK
        assert daemon.law.coactivation[5] == 25.0
        for bad in (cat.ParamSet(txn=12, param_id=0x0205, value=101.0),
                    cat.ParamSet(txn=13, param_id=0x0101, value=0.5)):
            answer = commands(bad)
            assert isinstance(answer, cat.TxnResult) and answer.status == cat.STATUS_OUT_OF_RANGE
        assert daemon.law.coactivation[5] == 25.0 and not daemon.law.lead.enabled(1)
        beyond = commands(cat.ParamGet(txn=14, param_id=0x0100 + 24))  # no joint 24
        assert isinstance(beyond, cat.ParamValue) and beyond.status == cat.STATUS_UNKNOWN_PARAM
        # with the bare open-loop law the position modes and GAINS are not there
        from llc.commands import CommandHandler
        from llc.laws import OpenLoopDuty

        bare = CommandHandler(cfg, OpenLoopDuty.from_config(cfg), link.loop.scheduler)
        refused = bare(cat.Enable(txn=7, joint_mask=1, mode=cat.MODE_POSITION))
        assert isinstance(refused, cat.TxnResult) and refused.status == cat.STATUS_UNSUPPORTED
        no_gains = bare(cat.Gains(txn=8, joint=0, stiffness=1.0, damping=0.0, feedforward=0.0))
        assert isinstance(no_gains, cat.TxnResult) and no_gains.status == cat.STATUS_UNSUPPORTED
    finally:
        a.close()
        b.close()


# ---- (b) the two cores in one process over a pty -------------------------------------------

def _pty() -> tuple[FdTransport, FdTransport]:
    """Both ends of one raw pty: thread-safe (the kernel's), no baud limit."""
    master, slave = os.openpty()
    set_raw(slave)
    return FdTransport(master, "pty-master"), FdTransport(slave, "pty-slave")


class MaskLog(NullHal):
    """The null backend, keeping every written mask by tick (tests only: it appends)."""

    def __init__(self, cfg: Robot3Config) -> None:
        super().__init__(cfg.robot.adc.channels, cfg.robot.adc.bits, cfg.robot.valves)
        self.masks: list[tuple[int, int]] = []

    def _do_write(self, tick: int, mask: int) -> None:
        if tick >= 0:
            self.masks.append((tick, mask))

    def energized(self, valve: int, ticks: int) -> int:
        """Energized ticks of `valve` over the newest `ticks` ticks written or skipped (-1 until
        that many have passed). A tick skipped in a stall (`llc.runner`) wrote nothing: the
        outputs held the mask written before it."""
        masks = self.masks
        if not masks or masks[-1][0] - masks[0][0] + 1 < ticks:
            return -1
        start, upper, total = masks[-1][0] - ticks + 1, masks[-1][0] + 1, 0
        for tick, mask in reversed(masks):  # each mask holds from its tick to the next write
            low = max(tick, start)
            total += (upper - low) * (mask >> valve & 1)
            upper = low
            if upper <= start:
                break
        return total


class FixedDuty:
    """A scenario: every joint open-loop, the same DUTY_CYCLES every period."""

    name = "fixed"

    def __init__(self, joints: int, duties: Sequence[int]) -> None:
        self.joints = joints
        self.message = cat.DutyCycles(duty=tuple(duties))

    def on_session(self, session: HlcSession) -> None:
        enable_all(session, self.joints)

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        return [self.message]


@WALL_CLOCK_DAEMONS  # both daemons in this process's threads, on the wall clock
def test_llc_and_hlc_cores_handshake_command_trip_the_watchdog_and_recover() -> None:
    cfg = _cfg()
    joint0 = cfg.robot.joints[0]
    duties = [0] * cfg.robot.valves
    duties[joint0.extensor_valve] = 37
    duties[cfg.robot.joints[5].flexor_valve] = 80
    llc_port, hlc_port = _pty()
    hal = MaskLog(cfg)
    llc = LlcDaemon(cfg, llc_port, hal, session_id=0x11C)
    results: list[dict[str, object]] = []
    llc_thread = threading.Thread(target=lambda: results.append(llc.run()), daemon=True)
    llc_thread.start()

    hlcs: list[tuple[HlcDaemon, threading.Thread]] = []

    def start_hlc(session_id: int) -> tuple[HlcDaemon, threading.Thread]:
        hlc = HlcDaemon(cfg, hlc_port, FixedDuty(len(cfg.robot.joints), duties), session_id=session_id)
        thread = threading.Thread(target=hlc.run, daemon=True)
        thread.start()
        hlcs.append((hlc, thread))
        return hlc, thread

    def commanded() -> bool:
        return llc.law.snapshot is not None and llc.law.snapshot[0] == (37.0, 0.0)

    try:
        hlc, hlc_thread = start_hlc(0x41C)
        assert _until(lambda: llc.session.state == LinkState.RUNNING and commanded())
        assert _until(lambda: hlc.session.counters.txn_ok >= 1)  # the ENABLE's answer came back
        assert hlc.session.state == LinkState.RUNNING
        ticks = 10 * cfg.llc.ticks_per_period  # 10 whole PWM periods: on-ticks = duty x 10
        ext0, flex0, flex5 = joint0.extensor_valve, joint0.flexor_valve, cfg.robot.joints[5].flexor_valve
        # polled, not timed: the window must lie wholly after every joint's next period start
        assert _until(lambda: hal.energized(ext0, ticks) == 370)
        assert _until(lambda: hal.energized(flex5, ticks) == 800)
        assert hal.energized(flex0, ticks) == 0
        assert _until(lambda: hlc.sensors.received >= 5)

        hlc.request_stop()  # the HLC goes silent: the watchdog makes every valve safe
        hlc_thread.join(5.0)
        # the session goes safe in the link thread; the law at the next tick, which adopts it
        assert _until(lambda: llc.session.safe and llc.law.safe)
        assert llc.session.counters.link_lost >= 1
        assert _until(lambda: all(mask == 0 for _, mask in hal.masks[-ticks:]))
        assert hal.last_mask == 0

        hlc2, hlc2_thread = start_hlc(0x42C)  # a new HLC: a fresh handshake, no LLC restart
        assert _until(lambda: llc.session.counters.handshakes >= 2 and commanded())
        assert _until(lambda: hal.energized(ext0, ticks) == 370)
        hlc2.request_stop()
        hlc2_thread.join(5.0)
    finally:
        for h, thread in hlcs:
            h.request_stop()
            thread.join(5.0)
        llc.request_stop()
        llc_thread.join(5.0)
        llc_port.close()
        hlc_port.close()
    assert not llc_thread.is_alive() and results
    summary = results[0]
    assert summary["valves_safe_at_end"] is True and hal.last_mask == 0
    assert summary["handshakes"] >= 2 and summary["sensor_frames_sent"] > 0


# ---- (c) two processes through the relay ---------------------------------------------------

@WALL_CLOCK_DAEMONS
def test_sim_at_realtime_speed_runs_llc_and_hlc_as_two_processes(realtime_stand: RealTimeRun) -> None:
    lines = realtime_stand.stdout.strip().splitlines()
    assert len(lines) == 1
    s = realtime_stand.summary
    llc, hlc = s["llc"], s["hlc"]
    assert llc["role"] == "llc" and hlc["role"] == "hlc"
    assert llc["handshakes"] >= 1 and hlc["handshakes"] >= 1
    assert hlc["sensor_frames_received"] >= 0.9 * llc["sensor_frames_sent"] > 0
    assert s["valves_safe_at_end"] is True and llc["valves_safe_at_end"] is True
    # the HLC's transactions (its enables and parameter sets) done, and the commands of its
    # posture control applied: foot forces for most periods (238 of 240 quiet; loose for a
    # loaded machine, whose late periods the HLC skips)
    assert hlc["txn_ok"] >= 1 and llc["foot_force_updates"] >= 0.5 * llc["sensor_frames_sent"]
    # the virtual robot in its own process, reached as hardware is: the LLC on the plant HAL
    assert s["processes"] == "llc + hlc + plant + relay" and llc["hal"] == "plant"
    assert s["plant"]["ended"] == "llc closed" and s["plant"]["error"] is None
    # the LLC's last tick was served; past it only by the ticks the plant went on through a
    # stall of the LLC's (a loaded machine: seen 621 ticks between its last tick and its
    # safe-state write), which it counts as held
    beyond = s["plant"]["served_tick"] - (llc["ticks"] - 1)
    assert 0 <= beyond <= s["plant"]["held_ticks"], (beyond, s["plant"])


@WALL_CLOCK_DAEMONS
def test_sim_at_realtime_speed_judges_a_posture_scenario_on_the_plants_truth(
        realtime_stand: RealTimeRun) -> None:
    """The HLC reads the plant process's truth (`--judge`) as lockstep's judge reads the sim
    HAL's: the scenario's figures in the summary, the body where the plant says it is."""
    s = realtime_stand.summary
    figures = s["figures"]
    assert {"height_end_m", "height_spread_last_2s_mm", "reached"} <= set(figures)
    # the judge's last row is the plant's body at about the end of the run
    assert figures["height_end_m"] == pytest.approx(s["plant"]["body_pose_end"]["z"], abs=0.02)


def test_sim_reports_a_failed_daemons_last_stderr_line() -> None:
    from tools.sim_cmd import DaemonFailed, _report

    proc = subprocess.Popen([sys.executable, "-c", "import sys; sys.exit(1)"], text=True)
    proc.wait()
    with pytest.raises(DaemonFailed, match="LLC daemon exited with 1: robot3 llc: it broke"):
        _report("LLC", proc, "", "warming up\nrobot3 llc: it broke\n")


# ---- (d) errors: one line, the contract's exit codes -----------------------------------------

@pytest.mark.parametrize(("argv", "code", "fragment"), [
    (["llc", "--hal", "null", "--port", "/nonexistent"], 1, "/nonexistent"),  # a device that is not there
    (["llc", "--hal", "null", "--port", "nope://x"], 2, "unknown URL scheme"),
    (["hlc", "--port", "/nonexistent"], 1, "/nonexistent"),
    (["llc", "--log", "pyproject.toml"], 2, "not a directory"),
    (["hlc", "--scenario", "fly"], 2, "unknown scenario 'fly' (valve-sweep, open-loop, stand, shove"),
    (["hlc", "--scenario", "open-loop"], 2, "--duty-file"),
    (["llc", "--duration", "0"], 2, "--duration"),
    (["hlc", "--scenario", "stand", "--judge", "/nonexistent", "--judge-wait", "nan"], 2, "--judge-wait"),
    # waited for (as `robot3 sim` asks, beside the plant it starts), then refused all the same
    (["hlc", "--scenario", "stand", "--judge", "/nonexistent", "--judge-wait", "0.2"], 2, "no plant process"),
])
def test_daemon_errors_are_one_line_with_the_contracts_exit_code(
        argv: list[str], code: int, fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0] and "Traceback" not in err[0]


@WALL_CLOCK_DAEMONS  # both daemons in this process's threads, on the wall clock
def test_sustained_overruns_make_the_llc_safe_and_refuse_sessions_until_it_recovers() -> None:
    cfg = _cfg()
    duties = [0] * cfg.robot.valves
    duties[cfg.robot.joints[0].extensor_valve] = 50
    llc_port, hlc_port = _pty()
    hal = MaskLog(cfg)
    llc = LlcDaemon(cfg, llc_port, hal, session_id=0x11D)
    late = [0]  # the late ticks the guard sees (injected: this machine's own lateness varies)
    llc.link.node.guard.overrun_count = lambda: late[0]
    results: list[dict[str, object]] = []
    llc_thread = threading.Thread(target=lambda: results.append(llc.run()), daemon=True)
    llc_thread.start()
    hlc = HlcDaemon(cfg, hlc_port, FixedDuty(len(cfg.robot.joints), duties), session_id=0x41D)
    hlc_thread = threading.Thread(target=hlc.run, daemon=True)
    hlc_thread.start()
    ticks = 10 * cfg.llc.ticks_per_period
    ext0 = cfg.robot.joints[0].extensor_valve
    try:
        assert _until(lambda: hal.energized(ext0, ticks) == 500)  # driven
        per_period = cfg.llc.ticks_per_period
        limit = cfg.llc.overrun_limit
        # two thirds of every period's ticks late, for as long as it takes: over the 50 % limit
        stop = threading.Event()

        def overrun() -> None:
            while not stop.is_set():
                late[0] += 2 * per_period // 3
                time.sleep(1.0 / cfg.llc.pwm_hz)

        hog = threading.Thread(target=overrun, daemon=True)
        hog.start()
        assert _until(lambda: llc.link.node.overrun_trips == 1)
        assert _until(lambda: all(mask == 0 for _, mask in hal.masks[-ticks:]))  # safe, not stale duties
        assert llc.session.safe and llc.session.refuse_sessions is not None and limit == 0.5
        assert _until(lambda: llc.session.counters.hello_refused >= 1)  # the HLC tried again: refused
        assert hal.last_mask == 0
        stop.set()  # on time again: after a second under half the limit, the HLC's HELLO is taken
        hog.join(2.0)
        assert _until(lambda: llc.session.refuse_sessions is None)
        assert _until(lambda: llc.session.counters.handshakes >= 2)
        assert _until(lambda: hal.energized(ext0, ticks) == 500)
        assert llc.link.node.overrun_trips == 1
    finally:
        stop.set()
        hlc.request_stop()
        hlc_thread.join(5.0)
        llc.request_stop()
        llc_thread.join(5.0)
        llc_port.close()
        hlc_port.close()
    assert results and results[0]["overrun_trips"] == 1
