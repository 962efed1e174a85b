"""A late tick behaves like a late interrupt (`llc.runner`'s skip policy).

A stall of 5 ms (40 ticks) is injected by a clock that reports the tick as that late. With
the policy the loop writes nothing through the stall (the outputs hold), samples nothing, and
resumes at the slot the clock is in, with the mask the pulse engine has there on absolute
time: every mask written after the stall is the one a run without the stall wrote at the same
tick. Without it (0), the stall's ticks are written back to back, the burst this replaces.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from llc.clock import VirtualClock
from llc.laws import ConstantDuty
from llc.runner import TickLoop
from llc.scheduler import TickScheduler
from tests.test_hal_and_loop import RecordingHal
from timeline.lockstep import run_lockstep

TICK_NS = 125_000
STALL_NS = 5_000_000  # 40 ticks


class StallingClock(VirtualClock):
    """Simulated time, but tick `at` starts `late_ns` late (a stall before it)."""

    def __init__(self, tick_hz: int, at: int, late_ns: int) -> None:
        super().__init__(tick_hz, epoch_ns=1_700_000_000_000_000_000)
        self.at, self.late_ns = at, late_ns

    def wait(self, tick: int) -> int:
        super().wait(tick)
        return self.late_ns if tick == self.at else 0


class WritesHal(RecordingHal):
    """The loop tests' recording HAL, its writes by tick (each tick written once at most)."""

    @property
    def written(self) -> dict[int, int]:
        writes = [(tick, mask) for kind, tick, mask in self.calls if kind == "write" and tick >= 0]
        assert len({tick for tick, _ in writes}) == len(writes), "a tick written twice"
        return dict(writes)

    @property
    def reads(self) -> list[int]:
        return [tick for kind, tick, _ in self.calls if kind == "read"]


def _run(ticks: int, at: int = -1, late_ns: int = 0, skip: int = 1, scheme: str = "simple",
         duties: Sequence[tuple[float, float]] | None = None,
         piece: int = 0) -> tuple[TickLoop, WritesHal, list[list[int]]]:
    """`piece` > 0: in `run` calls of that many ticks (a daemon's chunks, a replay's takes)."""
    cfg = load_config(None, [f"llc.pulse_scheme={scheme}"])
    joints = len(cfg.robot.joints)
    law = ConstantDuty(duties or [(10 + 3 * j, 60 - 2 * j) for j in range(joints)])
    sched = TickScheduler.from_config(cfg, law)
    hal = WritesHal()
    clock = StallingClock(cfg.llc.tick_hz, at, late_ns)
    hal.open(clock)
    loop = TickLoop(sched, hal, clock, late_skip_ticks=skip)
    masks: list[list[int]] = []  # every frame's per-tick mask record, in order

    def keep(rec: object) -> None:
        masks.append(list(rec.valve_mask))  # type: ignore[attr-defined]

    step = piece or ticks
    while loop.next_tick < ticks:
        loop.run(min(step, ticks - loop.next_tick), consume=keep)
    return loop, hal, masks


def test_a_5_ms_stall_holds_the_outputs_and_resumes_on_absolute_time() -> None:
    ref_loop, ref, _ = _run(400)
    loop, hal, masks = _run(400, at=150, late_ns=STALL_NS + 20_000)
    stalled = range(150, 190)
    # nothing written or sampled through the stall; one stall of 40 ticks, counted
    assert not any(t in hal.written for t in stalled)
    assert not any(t in hal.reads for t in stalled)
    assert loop.skips.rows(0, loop.skips.written) == [(150, 40, STALL_NS + 20_000)]
    assert loop.skips.skipped_ticks == 40 == loop.scheduler.counters.skipped
    assert loop.scheduler.counters.ticks == 400 and loop.next_tick == 400
    # every other tick written, and after the stall the same masks as without it, tick for tick
    assert set(hal.written) == set(range(400)) - set(stalled)
    assert all(hal.written[t] == ref.written[t] for t in range(190, 400))
    assert any(ref.written[t] != ref.written[149] for t in stalled)  # edges fell inside the stall
    # the tick record stays contiguous: the skipped ticks hold the mask last written, no sample
    frame = masks[1]  # ticks 100..199
    assert frame[50:90] == [hal.written[149]] * 40
    # the stall is in the histogram once, as the lateness of its first tick
    assert loop.histogram.count == 400 - 40 + 1 and loop.histogram.overruns == 1
    assert ref_loop.histogram.overruns == 0


def test_without_the_policy_a_stall_is_a_burst_of_every_tick() -> None:
    loop, hal, _ = _run(400, at=150, late_ns=STALL_NS, skip=0)
    assert set(hal.written) == set(range(400)) and loop.skips.written == 0


def test_a_tick_less_late_than_the_bound_runs() -> None:
    loop, hal, _ = _run(300, at=150, late_ns=3 * TICK_NS, skip=4)
    assert set(hal.written) == set(range(300)) and loop.skips.written == 0


@settings(max_examples=25, deadline=None)
@given(at=st.integers(100, 350), stall_ticks=st.integers(1, 120), extra_ns=st.integers(0, TICK_NS - 1),
       scheme=st.sampled_from(["simple", "predicted", "pfm"]), piece=st.sampled_from([0, 1, 7, 100]))
def test_any_stall_resumes_with_the_masks_of_a_run_without_it(at: int, stall_ticks: int, extra_ns: int,
                                                               scheme: str, piece: int) -> None:
    """From tick 100 on every joint's law has run once: a law skipped in a stall leaves the
    engine its last duty (a constant law's), so the masks cannot tell; before that a joint
    whose first law was skipped stays off for that period."""
    ticks = 500
    _, ref, _ = _run(ticks, scheme=scheme)
    loop, hal, masks = _run(ticks, at=at, late_ns=stall_ticks * TICK_NS + extra_ns, scheme=scheme,
                            piece=piece)
    resume = min(at + stall_ticks, ticks)
    assert loop.skips.skipped_ticks == resume - at
    assert set(hal.written) == set(range(ticks)) - set(range(at, resume))
    assert all(hal.written[t] == ref.written[t] for t in range(resume, ticks))
    # one record per tick, every tick: the skipped ones with the held mask
    record = [m for frame in masks for m in frame]
    assert len(record) == ticks
    held = hal.written[at - 1]
    assert record[at:resume] == [held] * (resume - at)


def test_a_logged_stall_is_accounted_by_log_check_and_replayed_without_a_difference(tmp_path: Path) -> None:
    """End to end in lockstep, the walk's position control on the simulated robot: a 5 ms stall
    of the LLC's tick at 1.5 s is skipped, logged as an event and counted in the status;
    `log check` finds /llc/ticks contiguous and counts the stall; `replay --into llc` skips the
    same ticks and reproduces every mask."""
    from mcaplog.inspect import check
    from replay.llc import replay_llc
    from replay.run import open_process
    from tools.sim_cmd import build_scenario

    cfg = load_config(None, ["sim.rest_s=0.5"])
    scenario = build_scenario("stand", None, cfg)
    result = run_lockstep(cfg, scenario, 2.0, consume=lambda rec: None, log_dir=tmp_path,
                          stalls={12_003: 40})
    assert result.loop.skips.rows(0, result.loop.skips.written) == [(12_003, 40, 40 * TICK_NS)]
    report = check(tmp_path)
    assert report["ok"], report["problems"]
    assert report["ticks"]["gaps"] == 0 and report["ticks"]["end_tick"] == 16_000
    assert report["ticks"]["stalls"] == 1 and report["ticks"]["skipped"] == 40
    replayed = replay_llc(open_process(tmp_path, "llc"))
    assert replayed["ticks_skipped"] == 40 and replayed["ticks_compared"] == 16_000
    assert replayed["differences"] == 0, replayed
