"""A hand-off reaches the tick whole, at one recorded tick (`llc.commits`), and that is what
makes a real-time run replay exactly."""

from __future__ import annotations

import json
import sys
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_config
from hal.null import NullHal
from llc.clock import VirtualClock
from llc.commits import Commits, CommitsFull
from llc.core import LlcCore
from protocol import catalog as cat
from tests.conftest import RealTimeRun
from tests.marks import WALL_CLOCK_DAEMONS
from tools.cli import main

# a program: ("stage", value), ("commit",) or ("adopt", tick)
Step = tuple[str, int]
steps = st.lists(st.one_of(st.tuples(st.just("stage"), st.integers(0, 999)),
                           st.tuples(st.just("commit"), st.just(0)),
                           st.tuples(st.just("adopt"), st.just(0))), max_size=60)


@given(steps)
@settings(max_examples=300)
def test_every_commit_is_made_once_whole_in_order_at_the_tick_recorded(program: list[Step]) -> None:
    commits = Commits(capacity=64)
    now = [0]  # the tick being adopted at, for the installs to record
    made: list[tuple[int, int]] = []  # (tick, value), in the order the tick made them
    staged: list[int] = []
    batches: list[list[int]] = []  # committed, in order
    adopted_ticks: list[int] = []  # the tick each batch was adopted at
    for kind, value in program:
        if kind == "stage":
            commits.stage(lambda v: made.append((now[0], v)), value)
            staged.append(value)
        elif kind == "commit":
            seq = commits.commit()
            assert seq == (len(batches) if staged else None)
            if staged:
                batches.append(staged)
                staged = []
        else:
            now[0] += 1
            before = commits.adopted
            commits.adopt(now[0])
            adopted_ticks += [now[0]] * (commits.adopted - before)
    assert len(adopted_ticks) == commits.adopted
    expected = [(t, v) for batch, t in zip(batches, adopted_ticks, strict=False) for v in batch]
    assert made == expected  # nothing staged-only or unadopted was made; each once, in order
    for seq in range(len(batches)):
        assert commits.adopted_at(seq) == (adopted_ticks[seq] if seq < len(adopted_ticks) else None)


def test_a_full_ring_refuses_the_commit_and_keeps_what_was_staged() -> None:
    commits = Commits(capacity=2)
    box: list[int] = []
    for v in (1, 2):
        commits.stage(box.append, v)
        assert commits.commit() == v - 1
    commits.stage(box.append, 3)
    with pytest.raises(CommitsFull, match="2 commits not adopted"):
        commits.commit()
    commits.adopt(10)
    assert box == [1, 2] and commits.commit() == 2  # the third, still staged, goes now
    commits.adopt(11)
    assert box == [1, 2, 3] and commits.adopted_at(2) == 11


def test_an_install_that_raises_is_counted_and_the_rest_of_the_commit_lands() -> None:
    commits = Commits()
    box: list[int] = []
    commits.stage(lambda: 1 / 0)
    commits.stage(box.append, 7)
    commits.commit()
    commits.adopt(3)
    assert box == [7] and commits.install_errors == 1 and commits.adopted_at(0) == 3


def test_a_tick_thread_never_sees_half_a_hand_off() -> None:
    """The producer hands over three values that belong together, as fast as it can; the
    consumer, in its own thread with threads switching as often as the interpreter allows,
    checks at every 'tick' that they still belong together."""
    commits = Commits()
    state = {"a": 0, "b": 0, "c": 0}
    torn: list[tuple[int, int, int]] = []
    done = threading.Event()

    def tick_thread() -> None:
        tick = 0
        while not done.is_set() or commits.adopted < commits.committed:
            if commits.committed != commits.adopted:
                commits.adopt(tick)
            a, b, c = state["a"], state["b"], state["c"]
            if not a == b == c:
                torn.append((a, b, c))
            tick += 1

    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    consumer = threading.Thread(target=tick_thread)
    consumer.start()
    try:
        for i in range(1, 3001):
            for key in ("a", "b", "c"):
                commits.stage(state.__setitem__, key, i)
            seq = commits.commit()
            assert seq is not None
            while commits.adopted_at(seq) is None:  # as the daemon's link thread waits
                pass
    finally:
        done.set()
        consumer.join()
        sys.setswitchinterval(switch)
    assert torn == [] and state == {"a": 3000, "b": 3000, "c": 3000}


def test_the_law_changes_nothing_the_tick_reads_until_the_tick_adopts_the_hand_off() -> None:
    cfg = load_config()
    core = LlcCore.build(cfg, NullHal.from_config(cfg), VirtualClock(cfg.llc.tick_hz))
    law, scheduler = core.law, core.scheduler
    commits = scheduler.commits
    law.stage_through(commits.stage)  # as the LLC node does
    joints = len(cfg.robot.joints)
    raw = [2048] * cfg.robot.adc.channels
    modes = [cat.MODE_POSITION] * 2 + [cat.MODE_OPEN_LOOP] * (joints - 2)
    mids = [(j.min_rad + j.max_rad) / 2 for j in cfg.robot.joints]
    law.publish(None, [m == cat.MODE_OPEN_LOOP for m in modes])
    law.publish_position(modes, mids, [(20.0, 0.5, 0.0)] * joints)
    law.step_background(raw)
    table = law.background.published if law.background is not None else None
    # handed over, not adopted: the tick's law is as it was (every joint disabled)
    assert law.safe and law.snapshot is None and all(law.duty(j, 0, 0, raw) is None for j in range(joints))
    assert law.latest is not None and law.latest_positional[:2] == (True, True)  # the link side's view
    assert law.background is not None and law.background.published is table
    assert commits.commit() == 0
    assert law.safe  # committed, still not adopted
    scheduler.take_hand_offs(5)
    assert commits.adopted_at(0) == 5 and not law.safe
    assert law.spring.command(0).stiffness == 20.0 and law.duty(2, 5, 0, raw) == (0.0, 0.0)
    assert law.background.published is not table
    # the safe state is a hand-off too
    law.publish_safe()
    commits.commit()
    assert not law.safe
    scheduler.take_hand_offs(6)
    assert law.safe and all(law.duty(j, 6, 0, raw) is None for j in range(joints))


@WALL_CLOCK_DAEMONS
def test_a_two_process_real_time_run_replays_into_the_llc_without_a_difference(
        realtime_stand: RealTimeRun, capsys: pytest.CaptureFixture[str]) -> None:
    """Whatever the machine's load did to the run (late ticks, watchdog trips), the replay
    repeats each hand-off at the tick the tick thread adopted it, on the pots of the sensor
    frame it read: every valve mask and every commanded duty the same. The run stands up
    under posture control: foot forces and joint set-points every period, as a walk's rise."""
    capsys.readouterr()
    code = main(["replay", str(realtime_stand.log), "--into", "llc", "--json", "-v"])
    out, err = capsys.readouterr()
    assert code in (0, 1) and out.strip(), f"replay exited {code} without a report: {err}"
    report = json.loads(out.strip().splitlines()[-1])
    link = report["link"]
    assert report["command_frames_fed"] > 20 and link["ticks_compared"] >= 20_000
    assert link["ticks_differing"] == 0 and link["duty_frames_differing"] == 0, link["first_differences"]


def test_the_node_keeps_the_last_few_sensor_frames_and_reads_the_one_named() -> None:
    from llc.node import SENSOR_FRAMES_KEPT, LlcNode

    class Quiet:
        def rx_errors(self) -> tuple[int, int]:
            return 0, 0

        def tx_dropped(self) -> int:
            return 0

        def counters(self) -> dict[str, int]:
            return {}

    cfg = load_config()
    core = LlcCore.build(cfg, NullHal.from_config(cfg), VirtualClock(cfg.llc.tick_hz))
    node = LlcNode(cfg, core.law, core.loop, core.tap, Quiet())
    n, channels = cfg.llc.ticks_per_period, cfg.robot.adc.channels
    for period in (0, 1, 2, 5, 9, 10, 11, 30):  # frames dropped between some: gaps
        node.sensor_frame(period * n, tuple([period] * channels))
    assert len(node._sent) == SENSOR_FRAMES_KEPT and sorted(node._sent) == [9, 10, 11, 30]
    node.boundary(31, 31 * n, [])  # no session: nothing to publish, but the pots are chosen
    assert node.computed_from == 30 and node.last_commit is None
    node.boundary(32, 32 * n, [], sensor=10)
    assert node.computed_from == 10 and node._pots()[0] == 10
    node.boundary(33, 33 * n, [], sensor=2)  # no longer kept: the newest, counted
    assert node.computed_from == 30 and node.sensor_frames_missing == 1
