"""`RealTimeClock` on a fake time source (no test depends on the machine's speed or sleeps),
and `RealtimeSetup` reporting each step applied or not, with monkeypatched system calls."""

from __future__ import annotations

import errno
import gc
import os
from collections.abc import Iterator

import pytest

from config import load_config
from config.schema import RealtimeConfig
from hal.null import NullHal
from llc import rtsetup
from llc.laws import ConstantDuty
from llc.rtclock import RealTimeClock
from llc.rtsetup import RealtimeSetup
from llc.runner import TickLoop
from llc.scheduler import TickScheduler

TICK_HZ = 8000
TICK_NS = 125_000
SPIN_NS = 40_000
T0 = 5_000_000_000


class FakeTime:
    """A monotonic clock that moves only when read (`read_ns` per read) or slept on (what was
    asked, plus `overshoot_ns`, like a late kernel wake-up). Records each requested wake."""

    def __init__(self, start: int = T0, read_ns: int = 100) -> None:
        self.now = start
        self.read_ns = read_ns
        self.overshoot_ns = 0
        self.wakes: list[int] = []  # the time each sleep asked to wake at

    def time_ns(self) -> int:
        t = self.now
        self.now += self.read_ns
        return t

    def sleep(self, seconds: float) -> None:
        assert seconds > 0
        wake = self.now + round(seconds * 1e9)
        self.wakes.append(wake)
        self.now = wake + self.overshoot_ns


def make_clock(fake: FakeTime, tick_hz: int = TICK_HZ, spin_ns: int = SPIN_NS) -> RealTimeClock:
    clock = RealTimeClock(tick_hz, spin_ns * 1e-9, time_ns=fake.time_ns, sleep=fake.sleep,
                          wall_ns=lambda: 1_700_000_000_000_000_000)
    clock.start()
    return clock


# ---- RealTimeClock ---------------------------------------------------------------------
def test_on_time_tick_sleeps_to_spin_margin_then_spins_to_the_deadline() -> None:
    fake = FakeTime()
    clock = make_clock(fake)
    t0 = clock.t0_ns
    late = clock.wait(1)
    # one sleep, asked to end spin_s before the deadline (give or take the reads before it)
    assert len(fake.wakes) == 1
    assert abs(fake.wakes[0] - (t0 + TICK_NS - SPIN_NS)) <= 2 * fake.read_ns
    assert 0 <= late < fake.read_ns  # then spun to the deadline itself
    assert clock.late_ticks == 0 and clock.overruns == 0


def test_lateness_is_how_long_after_the_deadline_the_tick_starts() -> None:
    fake = FakeTime()
    clock = make_clock(fake)
    fake.overshoot_ns = 50_000  # the kernel wakes us 50 us late: 10 us past the deadline
    late = clock.wait(1)
    assert 10_000 <= late <= 10_000 + 2 * fake.read_ns
    assert clock.late_ticks == 0  # the deadline had not passed when wait was called
    assert clock.overruns == 0


def test_a_late_tick_returns_at_once_without_sleeping() -> None:
    fake = FakeTime(read_ns=0)
    clock = make_clock(fake)
    fake.now = clock.deadline_ns(3) + 200_000
    assert clock.wait(3) == 200_000
    assert fake.wakes == []
    assert clock.late_ticks == 1 and clock.overruns == 1


def test_an_overrun_is_more_than_one_whole_tick_late() -> None:
    fake = FakeTime(read_ns=0)
    clock = make_clock(fake)
    fake.now = clock.deadline_ns(1) + TICK_NS
    assert clock.wait(1) == TICK_NS
    assert clock.overruns == 0
    fake.now = clock.deadline_ns(2) + TICK_NS + 1
    assert clock.wait(2) == TICK_NS + 1
    assert clock.overruns == 1 and clock.late_ticks == 2


def test_no_tick_is_skipped_and_the_phase_is_kept_after_a_stall() -> None:
    fake = FakeTime()
    clock = make_clock(fake)
    t0 = clock.t0_ns
    lates = []
    for tick in range(20):
        if tick == 5:
            fake.now += 725_000  # stopped for 725 us after tick 4 began: tick 5 is 600 us late
        lates.append(clock.wait(tick))
    # ticks 5..9 ran back to back, each one period less late than the one before
    assert 600_000 <= lates[5] < 601_000
    for tick in range(6, 10):
        assert lates[tick] == pytest.approx(lates[tick - 1] - TICK_NS, abs=1000)
    assert clock.overruns == 4  # 600, 475, 350, 225 us late; 100 us is not an overrun
    # tick 10 starts 25 us early (inside the spin margin: it spins); from tick 11 on the clock
    # sleeps again, to deadlines on the original schedule
    after = fake.wakes[-9:]
    for i, wake in enumerate(after):
        assert abs(wake - (t0 + (11 + i) * TICK_NS - SPIN_NS)) <= 2 * fake.read_ns
    assert all(late < fake.read_ns for late in lates[10:])


def test_deadlines_are_exact_when_the_period_is_not_a_whole_ns() -> None:
    fake = FakeTime()
    clock = make_clock(fake, tick_hz=3000)
    assert clock.deadline_ns(1) - clock.t0_ns == 333_333
    assert clock.deadline_ns(3000) - clock.t0_ns == 1_000_000_000  # no drift over a second


def test_no_sleep_when_the_spin_margin_covers_the_whole_tick() -> None:
    fake = FakeTime()
    clock = make_clock(fake, spin_ns=200_000)
    assert clock.wait(1) < fake.read_ns
    assert fake.wakes == []


def test_now_ns_is_wall_clock_time_on_the_schedule_s_time_base() -> None:
    fake = FakeTime(read_ns=0)
    clock = make_clock(fake)
    fake.now = clock.t0_ns + 2 * TICK_NS
    assert clock.now_ns() == 1_700_000_000_000_000_000 + 2 * TICK_NS


def test_negative_spin_is_refused() -> None:
    with pytest.raises(ValueError):
        RealTimeClock(TICK_HZ, -1e-6)


def test_tick_loop_on_the_real_time_clock_runs_every_tick_through_a_stall() -> None:
    """The runner and this clock together: a HAL write that stalls 1 ms is absorbed by
    back-to-back ticks, every tick still runs, and the histogram counts the overruns."""
    cfg = load_config()
    fake = FakeTime()
    sched = TickScheduler.from_config(cfg, ConstantDuty.uniform(len(cfg.robot.joints), 50, 50))

    class StallingHal(NullHal):
        def _do_write(self, tick: int, mask: int) -> None:
            if tick == 150:
                fake.now += 1_000_000

    hal = StallingHal.from_config(cfg)
    clock = make_clock(fake)
    loop = TickLoop(sched, hal, clock)
    hal.open(clock)
    try:
        result = loop.run(300, consume=lambda rec: None)
    finally:
        hal.close()
    assert result.ticks == 300 and hal.writes == 300 and sched.counters.ticks == 300
    hist = result.histogram
    assert hist.count == 300
    assert hist.overruns == clock.overruns == 7  # 1000 - 125 = 875 us late, then 750 .. 125 + x
    assert 875_000 <= hist.max_ns < 876_000


# ---- RealtimeSetup ---------------------------------------------------------------------
class FakeOs:
    """Stands in for the scheduling calls of `os`; `fail` maps a call name to an exception."""

    def __init__(self, fail: dict[str, OSError] | None = None) -> None:
        self.fail = fail or {}
        self.calls: list[tuple[str, object]] = []
        self.affinity = {0, 1}
        self.policy = 0

    def _maybe_fail(self, name: str) -> None:
        if name in self.fail:
            raise self.fail[name]

    def sched_getaffinity(self, pid: int) -> set[int]:
        return set(self.affinity)

    def sched_setaffinity(self, pid: int, cpus: set[int]) -> None:
        self._maybe_fail("sched_setaffinity")
        self.calls.append(("sched_setaffinity", set(cpus)))
        self.affinity = set(cpus)

    def sched_getscheduler(self, pid: int) -> int:
        return self.policy

    def sched_getparam(self, pid: int) -> os.sched_param:
        return os.sched_param(0)

    def sched_setscheduler(self, pid: int, policy: int, param: os.sched_param) -> None:
        self._maybe_fail("sched_setscheduler")
        self.calls.append(("sched_setscheduler", (policy, param.sched_priority)))
        self.policy = policy

    def set_timer_slack(self, ns: int) -> None:
        self._maybe_fail("set_timer_slack")
        self.calls.append(("set_timer_slack", ns))

    def get_timer_slack(self) -> int:
        return 50_000


@pytest.fixture
def restore_gc() -> Iterator[None]:
    was_enabled = gc.isenabled()
    yield
    gc.unfreeze()
    if was_enabled:
        gc.enable()


def install(monkeypatch: pytest.MonkeyPatch, fake: FakeOs) -> None:
    for name in ("sched_getaffinity", "sched_setaffinity", "sched_getscheduler",
                 "sched_getparam", "sched_setscheduler"):
        monkeypatch.setattr(os, name, getattr(fake, name))
    monkeypatch.setattr(rtsetup, "set_timer_slack", fake.set_timer_slack)
    monkeypatch.setattr(rtsetup, "get_timer_slack", fake.get_timer_slack)


RT = RealtimeConfig(spin_s=40e-6, cpu=1, gc_freeze=True, fifo_priority=80, timer_slack_ns=1)


def test_every_step_applied_and_undone_in_reverse(monkeypatch: pytest.MonkeyPatch,
                                                  restore_gc: None) -> None:
    fake = FakeOs()
    install(monkeypatch, fake)
    setup = RealtimeSetup(RT, TICK_NS)
    results = setup.apply()
    assert [r.name for r in results] == ["mlockall", "cpu_affinity", "timer_slack",
                                         "sched_fifo", "gc_freeze"]
    assert setup.applied == {"mlockall": False, "cpu_affinity": True, "timer_slack": True,
                             "sched_fifo": True, "gc_freeze": True}
    assert fake.affinity == {1} and fake.policy == os.SCHED_FIFO
    assert not gc.isenabled() and gc.get_freeze_count() > 0
    fake.calls.clear()
    setup.restore()
    assert fake.calls == [("sched_setscheduler", (0, 0)), ("set_timer_slack", 50_000),
                          ("sched_setaffinity", {0, 1})]
    assert gc.isenabled() and gc.get_freeze_count() == 0
    setup.restore()  # twice is harmless
    assert len(fake.calls) == 3


def test_fifo_not_permitted_is_reported_and_the_rest_still_applies(
        monkeypatch: pytest.MonkeyPatch, restore_gc: None) -> None:
    fake = FakeOs(fail={"sched_setscheduler": PermissionError(errno.EPERM, "Operation not permitted")})
    install(monkeypatch, fake)
    setup = RealtimeSetup(RT, TICK_NS)
    results = {r.name: r for r in setup.apply()}
    fifo = results["sched_fifo"]
    assert not fifo.applied and "not permitted" in fifo.detail and "80" in fifo.detail
    assert results["cpu_affinity"].applied and results["timer_slack"].applied
    assert fake.policy == 0
    fake.calls.clear()
    setup.restore()
    assert all(name != "sched_setscheduler" for name, _ in fake.calls)  # nothing to undo


def test_a_missing_cpu_and_a_failing_prctl_are_reported(monkeypatch: pytest.MonkeyPatch,
                                                        restore_gc: None) -> None:
    fake = FakeOs(fail={"sched_setaffinity": OSError(errno.EINVAL, "Invalid argument"),
                        "set_timer_slack": OSError(errno.EINVAL, "Invalid argument")})
    install(monkeypatch, fake)
    setup = RealtimeSetup(RealtimeConfig(cpu=7, fifo_priority=0, gc_freeze=False), TICK_NS)
    results = {r.name: r for r in setup.apply()}
    assert not results["cpu_affinity"].applied
    assert "cpu 7" in results["cpu_affinity"].detail
    assert "Invalid argument" in results["cpu_affinity"].detail
    assert not results["timer_slack"].applied and "Invalid argument" in results["timer_slack"].detail
    assert "not requested" in results["sched_fifo"].detail
    assert "not requested" in results["gc_freeze"].detail
    assert fake.affinity == {0, 1}
    setup.restore()
    assert fake.calls == []


def test_fifo_refused_when_the_clock_would_barely_sleep(monkeypatch: pytest.MonkeyPatch,
                                                        restore_gc: None) -> None:
    fake = FakeOs()
    install(monkeypatch, fake)
    rt = RealtimeConfig(spin_s=100e-6, cpu=-1, fifo_priority=80, gc_freeze=False)
    results = {r.name: r for r in RealtimeSetup(rt, TICK_NS).apply()}
    assert not results["sched_fifo"].applied and "throttled" in results["sched_fifo"].detail
    assert fake.policy == 0 and fake.calls == [("set_timer_slack", 1)]


def test_platform_without_the_calls_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delattr(os, "sched_setaffinity", raising=False)
    monkeypatch.delattr(os, "sched_setscheduler", raising=False)
    monkeypatch.setattr(rtsetup, "set_timer_slack", FakeOs().set_timer_slack)
    monkeypatch.setattr(rtsetup, "get_timer_slack", FakeOs().get_timer_slack)
    results = {r.name: r for r in RealtimeSetup(RealtimeConfig(gc_freeze=False), TICK_NS).apply()}
    assert not results["cpu_affinity"].applied and "not available" in results["cpu_affinity"].detail
    assert not results["sched_fifo"].applied and "not available" in results["sched_fifo"].detail


def test_mlockall_failure_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(flags: int) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(rtsetup, "mlockall", refuse)
    rt = RealtimeConfig(cpu=-1, fifo_priority=0, gc_freeze=False, timer_slack_ns=0)
    with RealtimeSetup(rt, TICK_NS, mlock=True) as results:
        step = results[0]
    assert step.name == "mlockall" and not step.applied and "not permitted" in step.detail
    assert step.as_dict() == {"name": "mlockall", "applied": False, "detail": step.detail}


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_the_real_prctl_reads_the_timer_slack() -> None:
    assert rtsetup.get_timer_slack() >= 0
