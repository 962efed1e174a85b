"""The LLC link thread's look for a frame's later commands (`LlcLink._tail_check`): the gap
after the first command is learned as the round trip is, and an HLC whose commands come all at
once costs a look only every few frames."""

from __future__ import annotations

from types import SimpleNamespace

from llc.daemon import ARRIVAL_POLL_NS, ARRIVAL_POLLS, FOLLOW_UP_START_NS, ROUND_TRIP_STEP_NS, LlcLink
from llc.loop_latency import LoopLatency

MS = 1_000_000


def _link() -> SimpleNamespace:
    latency = LoopLatency(8000, 100, 82)
    return SimpleNamespace(node=SimpleNamespace(latency=latency), _tail=None,
                           _follow_up_ns=FOLLOW_UP_START_NS, _takes_seen=0, _tails_missed=0)


def _pass(link: SimpleNamespace, now: int, taken_frame: int | None = None) -> None:
    if taken_frame is not None:
        link.node.latency.taken(taken_frame * 100 + 150, taken_frame + 2, taken_frame)
    LlcLink._tail_check(link, now)  # type: ignore[arg-type]


def test_the_gap_is_the_time_found_after_a_miss_and_shrinks_when_found_at_once() -> None:
    link = _link()
    _pass(link, 0, taken_frame=5)  # FOOT_FORCES of frame 5: look for the next a gap later
    assert link._tail == [5, 0, 0]
    _pass(link, FOLLOW_UP_START_NS)  # the look: nothing yet
    assert link._tail[2] == 1
    _pass(link, FOLLOW_UP_START_NS + 700_000, taken_frame=5)  # JOINT_SETPOINTS, found after a miss
    assert link._tail is None and link._follow_up_ns == FOLLOW_UP_START_NS + 700_000
    _pass(link, 100 * MS, taken_frame=6)
    _pass(link, 104 * MS, taken_frame=6)  # there at the first look: sooner next time
    assert link._follow_up_ns == 4 * MS - ROUND_TRIP_STEP_NS


def test_frames_with_one_command_are_probed_only_every_eighth_frame() -> None:
    link = _link()
    for frame in (1, 2):
        _pass(link, frame * 100 * MS, taken_frame=frame)
        for look in range(ARRIVAL_POLLS + 1):  # every look finds nothing: the frame had one command
            _pass(link, frame * 100 * MS + FOLLOW_UP_START_NS + look * ARRIVAL_POLL_NS)
        assert link._tail is None
    assert link._tails_missed == 2
    _pass(link, 300 * MS, taken_frame=3)
    assert link._tail is None  # no look for frame 3
    _pass(link, 1600 * MS, taken_frame=16)
    assert link._tail == [16, 1600 * MS, 0]  # a probe: an HLC that starts sending two is seen
