"""Teleop as the gait's pilot: `TeleopPilot`, an `hlc.missions.Pilot` over a `TeleopInput`.

Each HLC period of the gait, `command` returns the newest arrival if it is new (by sequence
number), once, and None otherwise: the gait (`hlc.behaviours.GaitBehaviour`) submits a command
to its limiter only when there is one, at that period's time, so the limiter's one timeout
(`hlc.command.timeout_s`, the contract's 0.5 s) runs on the HLC's own clock from the period the
command was taken — in the daemon, in lockstep and in a replay alike. A source that goes quiet
stops the robot there.

What arrived before the gait began (while the robot stood up, or before a re-entry after a lost
session) is not followed: the first period of a gait only notes the newest sequence number. A
driver sending at 10 Hz loses nothing by it; one who gave up waiting is not obeyed seconds late.

Pure: the input is read, never waited on; no clock.
"""

from __future__ import annotations

from hlc.command import VelocityCommand
from hlc.posture.estimate import BodyEstimate
from hlc.teleop.holder import Arrival, TeleopInput


class TeleopPilot:
    segment = "teleop"

    def __init__(self, teleop: TeleopInput) -> None:
        self.teleop = teleop
        self.taken = 0  # arrivals taken
        self._seen: int | None = None  # the newest sequence number taken or passed over
        self._unrecorded: Arrival | None = None  # taken since the record last asked

    def command(self, t: float, est: BodyEstimate) -> VelocityCommand | None:
        latest = self.teleop.latest()
        seq = 0 if latest is None else latest.seq
        seen, self._seen = self._seen, seq
        if seen is None or latest is None or seq == seen:  # the gait's first period, or nothing new
            return None
        self.taken += 1
        self._unrecorded = latest
        return latest.command

    @property
    def started(self) -> bool:
        """Has the gait begun (its first period noted what had arrived)? Before: standing up."""
        return self._seen is not None

    def pop_taken(self) -> Arrival | None:
        """The arrival taken since the last call (for the period's record, `hlc.teleop.record`)."""
        taken, self._unrecorded = self._unrecorded, None
        return taken
