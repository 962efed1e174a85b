"""The newest velocity command, held for the HLC loop: `TeleopInput`.

Sources run on their own threads (the live server's callback thread, the keyboard's) and
`offer` each command with its arrival time on the HLC's clock; the HLC's loop asks `current`
(or `reading`) once a period. Neither waits on the other beyond a lock held for a few field
assignments, so a slow source never delays the loop, and the loop never delays the SDK's thread.

Times are arguments, never read here, so the holder is deterministic: the shells pass
`time.monotonic()`, tests and replay pass their own clock.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from hlc.teleop.command import STOP, Source, TwistCommand, command_problem


@dataclass(frozen=True)
class TeleopReading:
    """What the loop reads in one period: the command to follow and why, and the counters.

    `command` is STOP when `timed_out`; `source` and `age_s` are the newest accepted command's
    (`age_s` None before any arrived)."""

    command: TwistCommand
    source: Source
    age_s: float | None
    timed_out: bool
    accepted: int  # commands taken from every source
    refused: int  # commands refused: not finite, or absurd magnitudes (command_problem)
    bad_messages: int  # messages that did not decode as a Twist
    last_problem: str  # why the newest refusal or bad message was, "" when none


class TeleopInput:
    """Thread-safe holder of the newest velocity command; STOP once none has come for
    `timeout_s`."""

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s > 0.0:
            raise ValueError(f"TeleopInput: timeout_s must be positive, got {timeout_s!r}")
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._command = STOP
        self._source: Source = "none"
        self._time_s: float | None = None
        self._accepted = 0
        self._refused = 0
        self._bad = 0
        self._problem = ""

    def offer(self, cmd: TwistCommand, t_s: float, source: Source) -> bool:
        """Take `cmd`, arrived at `t_s` from `source`; False (counted in `refused`) when it is
        malformed. The newest by arrival time wins: a command offered late with an older time
        (a source thread preempted between reading the clock and offering) does not replace a
        newer one, but still counts as accepted."""
        problem = command_problem(cmd)
        with self._lock:
            if problem is not None:
                self._refused += 1
                self._problem = f"{source}: {problem}"
                return False
            self._accepted += 1
            if self._time_s is None or t_s >= self._time_s:
                self._command, self._source, self._time_s = cmd, source, t_s
            return True

    def bad_message(self, reason: str) -> None:
        """Count a message that did not decode (`reason` says why, kept as `last_problem`)."""
        with self._lock:
            self._bad += 1
            self._problem = reason

    def current(self, now_s: float) -> TwistCommand:
        """The command to follow at `now_s`: the newest, or STOP once it is `timeout_s` old."""
        return self.reading(now_s).command

    def reading(self, now_s: float) -> TeleopReading:
        with self._lock:
            command, source, time_s = self._command, self._source, self._time_s
            counts = (self._accepted, self._refused, self._bad, self._problem)
        age = None if time_s is None else max(0.0, now_s - time_s)
        timed_out = age is None or age >= self.timeout_s
        return TeleopReading(STOP if timed_out else command, source, age, timed_out, *counts)
