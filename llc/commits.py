"""What the LLC node changes for the tick, handed over whole and adopted by the tick at one tick.

A hand-off of the node (a period boundary, an arrival of command frames) changes several
things the tick reads: the open-loop duties, every position joint's command, the kinematics
table, a joint's fault latch, the e-stop request. Written directly from the link thread they
appear one by one while the tick thread goes on, so a joint whose period begins in the
middle sees half of a hand-off — which no replay can repeat, and no law was designed for.

So the node's writes are *staged* (`stage(install, *args)`: the call is kept, not made) and
*committed* once at the end of the hand-off (`commit`), and the tick thread *adopts* every
commit at the start of its next step (`adopt`, called by `TickScheduler.step`): it makes the
staged calls, in order, and records the tick. Everything a joint's law reads changes between
two ticks, all at once, and the tick is known (`adopted_at`): the daemon logs it with the
hand-off, and `robot3 replay --into llc` repeats the hand-off at that tick. In the lockstep
timeline the commit is adopted by the next tick the timeline runs, the hand-off's own.

The staged calls run in the tick, so they must be stores of values prepared beforehand (the
link thread validates and computes; the tick installs): a commit of a whole posture costs the
tick a few microseconds. One producer (the node, in the link thread), one consumer (the tick),
no lock: a ring of `capacity` commits, each published by one store of the count after its slot
is written (as `llc.tap.SensorTap`). The producer never overtakes the consumer by a whole ring:
the daemon's link thread waits for each commit's adoption before its next hand-off, and the
lockstep timeline runs ticks between its hand-offs; `CommitsFull` says the rule was broken.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from llc.errors import LlcError

COMMIT_CAPACITY = 8  # commits in flight; a hand-off makes one, the tick adopts within a tick
Install = Callable[..., Any]
Staged = tuple[Install, tuple[Any, ...]]
Stage = Callable[..., None]  # stage(install, *args)


class CommitsFull(LlcError):
    """The node committed `capacity` hand-offs the tick has not adopted."""


class Commits:
    def __init__(self, capacity: int = COMMIT_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"commit capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._slots: list[list[Staged]] = [[] for _ in range(capacity)]
        self._ticks = [-1] * capacity
        self._staged: list[Staged] = []
        self.committed = 0  # written by the producer only
        self.adopted = 0  # written by the tick only
        self.install_errors = 0  # staged calls that raised in the tick (a bug: they are stores)

    # ---- the producer (the node) ----------------------------------------------------
    def stage(self, install: Install, *args: Any) -> None:
        """Keep the call `install(*args)` for the tick to make at the next commit's adoption."""
        self._staged.append((install, args))

    @property
    def staging(self) -> bool:
        return bool(self._staged)

    def commit(self) -> int | None:
        """Hand what was staged to the tick, whole; its sequence number, None if nothing was."""
        if not self._staged:
            return None
        seq = self.committed
        if seq - self.adopted >= self.capacity:
            raise CommitsFull(f"{self.capacity} commits not adopted by the tick (it has stopped?)")
        self._slots[seq % self.capacity] = self._staged
        self._staged = []
        self.committed = seq + 1  # last: the slot is complete before the tick can see it
        return seq

    def adopted_at(self, seq: int) -> int | None:
        """The tick at whose start commit `seq` was adopted, None while it is not."""
        if seq >= self.adopted:
            return None
        return self._ticks[seq % self.capacity]

    # ---- the consumer (the tick) ----------------------------------------------------
    def adopt(self, tick: int) -> None:
        """Make every committed call, commit by commit, in order; record `tick`. Real-time:
        the calls are the node's prepared stores."""
        seq = self.adopted
        while seq < self.committed:
            slot = seq % self.capacity
            for install, args in self._slots[slot]:
                try:
                    install(*args)
                except Exception:  # the tick goes on; the rest of the commit still lands
                    self.install_errors += 1
            self._ticks[slot] = tick
            seq += 1
            self.adopted = seq


class Staging:
    """A law's link-side writes, made at once (a test, a tool, a law of its own) or, once
    `stage_through(commits.stage)`, staged for the tick to adopt (the LLC node's law). The law
    keeps its own view of what it handed over (adopted or not), which the link side reads."""

    _stage: Stage | None = None

    def stage_through(self, stage: Stage | None) -> None:
        self._stage = stage

    def hand_over(self, install: Install, *args: Any) -> None:
        """`install(*args)` now, or staged for the tick (its args prepared: the tick only stores)."""
        if self._stage is None:
            install(*args)
        else:
            self._stage(install, *args)
