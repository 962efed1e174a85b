"""The LLC's stall events (`llc.runner`'s skip policy): one wording, written by the LLC node
to /llc/events and read back by `robot3 log check` and `robot3 replay --into llc`."""

from __future__ import annotations

import re
from collections.abc import Iterable

SKIP_EVENT = re.compile(r"ticks (\d+)\.\.(\d+) skipped \((\d+)\)")


def skip_event(first_tick: int, ticks: int, late_ns: int) -> str:
    """The log event of one stall (the LLC node writes it, `recorded_skips` reads it back)."""
    return (f"ticks {first_tick}..{first_tick + ticks - 1} skipped ({ticks}): the tick started "
            f"{late_ns / 1e6:.3f} ms late; outputs held, nothing sampled")


def recorded_skips(messages: Iterable[str]) -> dict[int, int]:
    """{first tick: ticks skipped} of the stall events among `messages` (a replay repeats them)."""
    out = {}
    for message in messages:
        m = SKIP_EVENT.match(message)
        if m is not None:
            out[int(m.group(1))] = int(m.group(3))
    return out
