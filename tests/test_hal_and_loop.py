"""The HAL base class, the backend registry and the tick loop that joins them."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import pytest

from config import Robot3Config, load_config
from hal import HalCapabilityError, HalError, HalUnavailableError, create_hal
from hal.base import Capabilities, Hal
from hal.registry import BACKENDS
from llc.clock import Clock, VirtualClock
from llc.laws import ConstantDuty
from llc.runner import TickLoop
from llc.scheduler import TickScheduler


class RecordingHal(Hal):
    """Records every call; can be told to fail at a given tick."""

    name = "recording"

    def __init__(self, fail_write_at: int = -2, fail_read_at: int = -2) -> None:
        super().__init__()
        self.calls: list[tuple[str, int, int]] = []
        self.fail_write_at = fail_write_at
        self.fail_read_at = fail_read_at
        self.closed = False

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        return cls()

    @property
    def capabilities(self) -> Capabilities:
        return Capabilities(42, 12, 48, 10_000, 1, False, False)

    def _do_open(self) -> None:
        pass

    def _do_close(self) -> None:
        self.closed = True

    def _do_write(self, tick: int, mask: int) -> None:
        if tick == self.fail_write_at:
            raise OSError("bus error")
        self.calls.append(("write", tick, mask))

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        if tick == self.fail_read_at:
            raise HalError("adc timeout")
        for ch in channels:
            out[ch] = 1000 + ch
            self.calls.append(("read", tick, ch))


def _loop(hal: Hal, scheme: str = "simple") -> TickLoop:
    cfg = load_config(None, [f"llc.pulse_scheme={scheme}"])
    sched = TickScheduler.from_config(cfg, ConstantDuty.uniform(24, 50, 20))
    clock = VirtualClock(cfg.llc.tick_hz, epoch_ns=1_700_000_000_000_000_000)
    hal.open(clock)
    return TickLoop(sched, hal, clock)


def test_the_loop_writes_last_ticks_mask_then_samples_the_slot() -> None:
    hal = RecordingHal()
    loop = _loop(hal)
    expected = [loop.scheduler.output]
    sched = loop.scheduler
    loop.run(300)
    writes = [(t, m) for kind, t, m in hal.calls if kind == "write" and t >= 0]
    assert [t for t, _ in writes] == list(range(300))
    # replay the core alone: the mask written at k is what step(k-1) returned
    replay = TickScheduler.from_config(load_config(), ConstantDuty.uniform(24, 50, 20))
    for tick in range(299):
        replay.raw[:] = sched.raw  # samples do not affect a constant law
        expected.append(replay.step(tick))
    assert [m for _, m in writes] == expected
    reads = [(t, ch) for kind, t, ch in hal.calls if kind == "read"]
    assert reads[:3] == [(0, 24), (2, 25), (4, 26)]  # L1's strain gages first, every other tick
    frame = sched.frames.pop()
    assert frame is not None and frame.adc_raw[0] == 1024 and frame.adc_tick[:3] == [0, 2, 4]


def test_a_write_fault_reaches_the_safe_state_and_names_the_backend() -> None:
    hal = RecordingHal(fail_write_at=150)
    loop = _loop(hal)
    with pytest.raises(HalError, match="recording: write at tick 150 failed: bus error"):
        loop.run(400)
    assert hal.calls[-1] == ("write", -1, 0)  # the safe-state write
    assert hal.last_mask == 0


def test_a_read_fault_reaches_the_safe_state() -> None:
    hal = RecordingHal(fail_read_at=40)
    loop = _loop(hal)
    with pytest.raises(HalError, match="adc timeout"):
        loop.run(400)
    assert hal.calls[-1] == ("write", -1, 0)


def test_close_is_safe_and_idempotent() -> None:
    hal = RecordingHal()
    _loop(hal).run(120)
    hal.close()
    hal.close()
    assert hal.closed and hal.calls[-1] == ("write", -1, 0)
    assert not hal.is_open


def test_masks_beyond_the_valves_are_never_written() -> None:
    hal = RecordingHal()
    hal.open(VirtualClock(8000))
    hal.write_outputs(0, (1 << 60) | 0b101)
    assert hal.calls[-1] == ("write", 0, 0b101)


def test_capability_checks_refuse_what_the_backend_cannot_do() -> None:
    hal = RecordingHal()
    with pytest.raises(HalCapabilityError, match="tick_hz 20000"):
        hal.check(20_000, 1, False)
    with pytest.raises(HalCapabilityError, match="at most 1"):
        hal.check(8000, 2, False)
    with pytest.raises(HalCapabilityError, match="continuous"):
        hal.check(8000, 1, True)
    hal.check(8000, 1, False)


def test_registry_names_unknown_backends_and_missing_packages(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config()
    with pytest.raises(HalUnavailableError, match=r"unknown HAL backend 'nope'.*known: .*null"):
        create_hal("nope", cfg)
    monkeypatch.setitem(BACKENDS, "fancy", ("robot3_missing_driver_pkg.fancy", "Fancy"))
    with pytest.raises(HalUnavailableError, match="needs the package 'robot3_missing_driver_pkg'"):
        create_hal("fancy", cfg)
    assert create_hal("null", cfg).capabilities.digital_outputs == 48


class LateClock(Clock):
    """Reports the lateness it is given for chosen ticks."""

    def __init__(self, late: dict[int, int]) -> None:
        super().__init__(8000)
        self.late = late
        self.waited: list[int] = []

    def start(self) -> None:
        pass

    def wait(self, tick: int) -> int:
        self.waited.append(tick)
        return self.late.get(tick, 0)

    def now_ns(self) -> int:
        return 0


def test_overruns_are_counted_and_no_tick_is_skipped() -> None:
    cfg = load_config()
    sched = TickScheduler.from_config(cfg, ConstantDuty.uniform(24, 50, 50))
    hal = create_hal("null", cfg)
    clock = LateClock({10: 125_000, 11: 125_001, 12: 900_000, 13: 40_000})
    hal.open(clock)
    loop = TickLoop(sched, hal, clock)
    result = loop.run(200)
    assert clock.waited == list(range(200))
    assert result.histogram.overruns == 2  # more than one tick period late
    assert result.histogram.max_ns == 900_000
    assert sched.counters.ticks == 200


def test_stop_request_ends_at_a_frame_boundary_and_resumes() -> None:
    cfg = load_config()
    sched = TickScheduler.from_config(cfg, ConstantDuty.uniform(24, 50, 50))
    hal = create_hal("null", cfg)
    clock = VirtualClock(8000)
    hal.open(clock)
    loop = TickLoop(sched, hal, clock)
    seen: list[int] = []

    def consume(frame: object) -> None:
        seen.append(getattr(frame, "first_tick", -1))
        loop.request_stop()

    result = loop.run(1000, consume=consume)
    assert result.stopped_early and result.ticks == 100 and seen == [0]
    loop.stop_requested = False
    assert loop.run(100).ticks == 100 and loop.next_tick == 200


def test_virtual_clock_time_is_the_run_start_plus_ticks() -> None:
    clock = VirtualClock(8000, epoch_ns=1_700_000_000_000_000_000)
    clock.start()
    clock.wait(8000)
    assert clock.now_ns() == 1_700_000_001_000_000_000
