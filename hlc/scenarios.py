"""What the HLC daemon commands, period by period: the scenarios of `robot3 hlc --scenario`.

A scenario is asked for its commands once per PWM period while the link is up, with the
period counted from the first period after the first handshake (so a duty file's rows keep
their meaning across a link loss and recovery), and is told of every new session so it can
submit its transactions again (the LLC forgets every joint's mode when a session ends).
Pure: no I/O, no clock. The posture scenarios are in `hlc.posture_scenarios`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Protocol

from config.dutyfile import DutyRow
from config.schema import Robot3Config
from protocol import catalog as cat
from protocol.session import HlcSession

Command = cat.FootForces | cat.JointSetpoints | cat.DutyCycles  # the latest-value state messages
SCENARIOS = ("valve-sweep", "open-loop", "stand", "shove", "payload", "airwalk", "walk", "turn", "square",
             "terrain")  # from stand on: hlc.posture_scenarios (posture control, IK, gait, steering)


class Scenario(Protocol):
    name: str

    def on_session(self, session: HlcSession) -> None:
        """A session has just started: submit what the LLC must be told again."""
        ...

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        """Latest-value messages for `period` (0 = the first period after the first handshake)."""
        ...


def enable_all(session: HlcSession, joints: int, mode: int = cat.MODE_OPEN_LOOP) -> None:
    """Submit ENABLE of every joint; a full transaction queue (a long-dead link) is left as it is."""
    with contextlib.suppress(OverflowError):
        session.submit(cat.Enable(txn=0, joint_mask=(1 << joints) - 1, mode=mode))


class ValveSweepScenario:
    """Open-loop duty sweep: every valve follows a triangle 0..100..0 % over `sweep_s`, each
    valve 1/V of a cycle after the one before: one DUTY_CYCLES (55 bytes, 38 % of the 144
    bytes a period 115200 bps carries downlink) every period."""

    name = "valve-sweep"

    def __init__(self, cfg: Robot3Config, sweep_s: float = 4.0) -> None:
        self.joints = len(cfg.robot.joints)
        self.valves = cfg.robot.valves
        periods = max(2, round(sweep_s * cfg.llc.pwm_hz))
        half = periods / 2
        self._wave = tuple(round(100 * (k / half if k < half else (periods - k) / half))
                           for k in range(periods))
        self._offset = tuple(v * periods // self.valves for v in range(self.valves))

    def duty(self, period: int) -> tuple[int, ...]:
        wave, n = self._wave, len(self._wave)
        return tuple(wave[(period + off) % n] for off in self._offset)

    def on_session(self, session: HlcSession) -> None:
        enable_all(session, self.joints)

    def plan(self, period: int) -> dict[str, object]:
        """For the log: where in the sweep the HLC is (valve 0's phase)."""
        return {"sweep_phase": (period % len(self._wave)) / len(self._wave)}

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        return [cat.DutyCycles(duty=self.duty(period))]


class OpenLoopScenario:
    """The contract's `--duty-file`: row `period` holds from that period (counted from the
    first period after the handshake) until the next row; 0 % before the first row. Sent
    every period (latest-value state: a lost one is replaced by the next, and it feeds the
    LLC's watchdog)."""

    name = "open-loop"

    def __init__(self, cfg: Robot3Config, rows: Sequence[DutyRow]) -> None:
        self.joints = len(cfg.robot.joints)
        self._rows = sorted(rows, key=lambda r: r.period)
        self._zero = cat.DutyCycles(duty=(0,) * cfg.robot.valves)
        self._messages = [cat.DutyCycles(duty=tuple(r.duties)) for r in self._rows]
        self._cursor = -1  # index of the row in force

    def on_session(self, session: HlcSession) -> None:
        enable_all(session, self.joints)

    def plan(self, period: int) -> dict[str, object]:
        """For the log: which duty-file row is in force."""
        row = self._rows[self._cursor].period if self._cursor >= 0 else -1
        return {"duty_file_row_period": row}

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        rows = self._rows
        while self._cursor + 1 < len(rows) and rows[self._cursor + 1].period <= period:
            self._cursor += 1  # periods only move forward
        return [self._zero if self._cursor < 0 else self._messages[self._cursor]]
