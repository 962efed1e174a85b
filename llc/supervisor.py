"""The LLC's overrun guard (`llc.overrun_limit`): an LLC that cannot keep its ticks drives no valve.

Checked once per period boundary against the tick loop's count of late ticks: over the last
second (a ring of per-period counts) more late ticks than the limit allows ends the session
(valves safe at the next tick) and refuses new ones until the rate is back under half the
limit — duties that arrive late and stale must not drive valves. (The link's own watchdog is
the session's, `protocol.session.LlcSession.supervise`.) Why the default is 0.5, from the
measured worst seconds of the deployed daemons (2.75 % quiet, 24.7 % beside a test suite on
both CPUs): docs/TIMING.md, "The overrun guard".
"""

from __future__ import annotations

from collections.abc import Callable

from llc.commands import Events
from protocol.session import LlcSession


class OverrunGuard:
    def __init__(self, limit: float, pwm_hz: int, ticks_per_period: int, overrun_count: Callable[[], int],
                 events: Events) -> None:
        self.limit = limit
        self.n = ticks_per_period
        # the tick loop's count of late ticks (a test injects its own)
        self.overrun_count = overrun_count
        self.events = events
        self._ring = [0] * max(1, pwm_hz)  # per-period overruns, the last second
        self._window = 0
        self._total = 0
        self.trips = 0

    def check(self, period: int, session: LlcSession) -> None:
        limit = self.limit
        if limit <= 0.0:
            return
        total = self.overrun_count()
        ring, k = self._ring, period % len(self._ring)
        self._window += (total - self._total) - ring[k]
        ring[k] = total - self._total
        self._total = total
        ticks = len(ring) * self.n
        if session.refuse_sessions is None:
            if self._window > limit * ticks:
                self.trips += 1
                share = 100.0 * self._window / ticks
                reason = (f"LLC overrunning: {share:.0f} % of the last second's ticks late (limit "
                          f"{100 * limit:.0f} %); valves safe, no session until it recovers")
                session.drop(reason)
                session.refuse_sessions = reason
                self.events("error", reason)
        elif self._window <= 0.5 * limit * ticks:
            session.refuse_sessions = None
            self.events("info", "LLC ticks on time again: sessions accepted")
