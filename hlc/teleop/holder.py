"""The newest velocity command a teleop source offered, held for the HLC loop: `TeleopInput`.

Sources run on their own threads (the live server's callback thread, the keyboard's) and
`offer` each command with its arrival time; the HLC's loop reads `latest()` once a period
(`hlc.teleop.pilot.TeleopPilot`). Neither waits on the other beyond a lock held for a few field
assignments, so a slow source never delays the loop, and the loop never delays the SDK's thread.

Each accepted command that becomes the newest gets the next sequence number, so a reader tells
a new arrival from the one it already took — even an identical command sent again, which is
what keeps a held command alive. The holder has no timeout: how long a command holds is the
velocity command's one rule (`hlc.command.CommandLimiter`, `hlc.command.timeout_s`), counted
from the period the command is taken, for every source alike.

Times are arguments, never read here, so the holder is deterministic: the shells pass
`time.monotonic()`, tests and replay pass their own clock.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from hlc.command import VelocityCommand
from hlc.teleop.command import Source, command_problem


@dataclass(frozen=True)
class Arrival:
    """One accepted command: what, when it arrived (s, the offering clock), from where, and its
    sequence number (1 for the first; each newer arrival one more)."""

    command: VelocityCommand
    t_s: float
    source: Source
    seq: int


@dataclass(frozen=True)
class TeleopCounters:
    accepted: int  # commands taken from every source
    refused: int  # commands refused: not finite, or absurd magnitudes (command_problem)
    bad_messages: int  # messages that did not decode as a Twist
    last_problem: str  # why the newest refusal or bad message was, "" when none


class TeleopInput:
    """Thread-safe holder of the newest accepted velocity command (module doc)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: Arrival | None = None
        self._accepted = 0
        self._refused = 0
        self._bad = 0
        self._problem = ""

    def offer(self, cmd: VelocityCommand, t_s: float, source: Source) -> bool:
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
            latest = self._latest
            if latest is None or t_s >= latest.t_s:
                self._latest = Arrival(cmd, t_s, source, 1 if latest is None else latest.seq + 1)
            return True

    def bad_message(self, reason: str) -> None:
        """Count a message that did not decode (`reason` says why, kept as `last_problem`)."""
        with self._lock:
            self._bad += 1
            self._problem = reason

    def latest(self) -> Arrival | None:
        """The newest accepted command (None before any)."""
        with self._lock:
            return self._latest

    def counters(self) -> TeleopCounters:
        with self._lock:
            return TeleopCounters(self._accepted, self._refused, self._bad, self._problem)
