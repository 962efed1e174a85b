"""Cruse leg coordination: six step-cycle state machines coupled by PEP-shifting mechanisms.

The seed's Appendix (Robot 3 air-walking, Figure 23, uses this, seed ch. 5): "The legs cycle
between the Anterior Extreme Position (AEP) and the Posterior Extreme Position (PEP). A cycling
leg transitions into its Swing phase at the PEP and ends Swing at the AEP ... Each leg adjusts
the PEP position of its neighbors with three possible mechanisms, where the output of each
mechanism depends on the position of the sending leg."

Units. Each leg's foot position along its step axis is normalised: ``s = 1`` at the AEP,
``s = 0`` at the nominal PEP, so one unit is ``GaitConfig.stance_length_m``. A PEP shift is in
the same units, anterior (towards the AEP) positive.

The receiving leg's effective PEP is the nominal PEP plus the sum of what its senders send::

    pep_i = clip(0 + sum_j d_ji, -inf, 1 - min_stance)

and a stance leg starts its swing once ``s_i <= pep_i``. The mechanisms (``w`` = strength):

* Mechanism 1 (seed: "When the sending leg is in Swing, Mechanism 1 inhibits Swing in the
  receiving leg by moving its PEP posteriorly"): ``d = -w1`` while the sender swings. The
  seed gives no magnitude; the default (3.0) exceeds the sum of every excitation a leg can
  receive (at most 2 * 0.5 + 2 * 0.3 = 1.6) plus the posterior limit (0.25), so with the
  defaults a leg never lifts while a neighbour it listens to is in the air.
* Mechanism 2 (seed: "Shortly after the sending leg establishes Stance, Mechanism 2
  temporarily encourages Swing in the receiving leg by moving its PEP anteriorly"):
  ``d = +w2`` for ``m2_window_s`` after the sender's touch-down. [The rectangular window in
  time is this implementation's reading of "shortly after ... temporarily"; Cruse 1990 (seed
  ref. [5]/[14]) describes the effect qualitatively too.]
* Mechanism 3 (seed: "While the sending leg is in Stance, Mechanism 3 increasingly
  encourages Swing in the receiving leg by moving its PEP anteriorly"):
  ``d = +w3 * clip((p - theta) / (1 - theta), 0, 1)`` with ``p = 1 - s_sender`` the
  sender's stance progress (0 at its AEP, 1 at its nominal PEP) and ``theta =
  m3_threshold``. [The seed says only "increasingly". The linear ramp past a threshold
  follows the form of Cruse's published rule 3 ("the later the anterior leg is in its
  stance, the more", Cruse 1990) as robot implementations such as Robot 2's (Espenschied et
  al. 1996, the seed's ref. [9]) and Calvitti & Beer 2000 state it — cited from memory, not
  checked against those papers here; the threshold and the strengths are this
  implementation's choices, tuned so tests/test_gait.py holds.]

The network (seed: "The Mechanisms are typically networked as shown" — the figure itself is
not in the text we have; this is Cruse's published network, Cruse 1990, Cruse et al. 1995, as
summarised by Dürr 2005, J. Exp. Biol. 208:2253, Figs. 2 and 5): mechanisms 1 and 2 act
ipsilaterally in the rostral direction (from a caudal leg to the leg in front of it) and
between the two legs of a segment (both ways); mechanism 3 acts ipsilaterally in the caudal
direction (from a leg to the leg behind it) and between the two legs of a segment. [Dürr notes
that rule 1 may not act from the middle to the front leg in the insect; we keep it there.] No
arrows join legs of different segments and sides (e.g. L1 and R2), nor the front and rear
legs.

Added to Cruse's network here: mechanism 1 also acts ipsilaterally in the caudal direction
(strength ``m1_caudal``), so a swinging leg also holds the leg behind it on the ground. Cruse's
rostral-only inhibition lets a rear leg lift while the leg in front of it is still in the air
(we measured such overlaps at 0.1-0.6 m/s without it); with it, no two neighbours (ipsilateral
adjacent or the two legs of a segment) are ever in swing together. ``m1_caudal = 0`` restores
Cruse's network.

Extras that are this implementation's, not the seed's:

* ``posterior_limit``: stance never carries a foot behind it; an inhibited leg waits there
  (``stalled``) instead of lifting next to a swinging neighbour (on the ground that would
  drag the foot — a walking controller should slow the body instead).
* ``min_stance``: no PEP shift can make a leg lift within ``min_stance`` of its AEP.
* Several legs reaching their PEP in one step start their swings one at a time, the one
  furthest past its PEP first (ties: the order L1 R1 L2 R2 L3 R3), each start re-evaluating
  the others' PEPs — so mechanism 1 also separates simultaneous lift-offs.
* Swing follows a minimum-jerk profile in time from the lift-off point to the AEP over
  ``swing_duration_s``; a ``touched_down`` report ends it early, once past
  ``EARLY_TOUCHDOWN`` of the swing time (the leg then starts its stance where it landed).

Everything is a deterministic function of the state and the inputs (no randomness, no clock).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from config.schema import GaitConfig

LEGS: tuple[str, ...] = ("L1", "R1", "L2", "R2", "L3", "R3")
EARLY_TOUCHDOWN = 0.5  # swing-time fraction after which a touch-down report ends the swing

Mechanism = int  # 1, 2 or 3


def leg_index(name: str) -> int:
    return LEGS.index(name)


def _side(i: int) -> int:
    return i % 2  # 0 left, 1 right


def _segment(i: int) -> int:
    return i // 2  # 0 front, 1 middle, 2 rear


@dataclass(frozen=True)
class Coupling:
    """One arrow of the network: `sender` shifts `receiver`'s PEP with `mechanism`."""

    sender: int
    receiver: int
    mechanism: Mechanism
    contralateral: bool
    caudal: bool = False  # mechanism 1 sent backwards (`m1_caudal`): this implementation's addition


def network() -> tuple[Coupling, ...]:
    """Cruse's network (see the module docstring), as (sender, receiver, mechanism) arrows."""
    arrows: list[Coupling] = []
    for i in range(6):
        for j in range(6):
            if i == j:
                continue
            same_side = _side(i) == _side(j)
            if same_side and _segment(i) == _segment(j) + 1:  # i directly behind j: rostral
                arrows += [Coupling(i, j, 1, False), Coupling(i, j, 2, False)]
            elif same_side and _segment(i) + 1 == _segment(j):  # i directly in front of j: caudal
                arrows += [Coupling(i, j, 3, False), Coupling(i, j, 1, False, caudal=True)]
            elif not same_side and _segment(i) == _segment(j):  # the other leg of the segment
                arrows += [Coupling(i, j, 1, True), Coupling(i, j, 2, True), Coupling(i, j, 3, True)]
    return tuple(arrows)


def neighbour_pairs() -> tuple[tuple[int, int], ...]:
    """Unordered neighbouring leg pairs: ipsilateral adjacent and the contralateral pairs."""
    pairs = {tuple(sorted((c.sender, c.receiver))) for c in network()}
    return tuple(sorted((a, b) for a, b in pairs))


def min_jerk(tau: float) -> tuple[float, float]:
    """The minimum-jerk profile 10t^3 - 15t^4 + 6t^5 on [0, 1] and its derivative."""
    t = min(max(tau, 0.0), 1.0)
    return t**3 * (10.0 - 15.0 * t + 6.0 * t * t), 30.0 * t * t * (1.0 - t) ** 2


@dataclass(frozen=True)
class LegCommand:
    """One leg's output of a step.

    `position` is the normalised target along the step axis (1 AEP, 0 nominal PEP), `target_m`
    the same in metres from the step's centre (forward positive), `velocity` / `velocity_m_s`
    their time derivatives. `phase` is in [0, 1): stance occupies [0, 0.5) (progress from the
    touch-down point to the current effective PEP — an estimate, as the PEP moves), swing
    [0.5, 1) (fraction of the swing time). `swing_progress` is the swing-time fraction (0 in
    stance) and `liftoff` the normalised point the swing started from, for the trajectory.
    """

    leg: str
    swing: bool
    phase: float
    position: float
    velocity: float
    target_m: float
    velocity_m_s: float
    pep: float
    swing_progress: float
    liftoff: float
    stalled: bool


class CruseNetwork:
    """Six coupled step cycles. `step()` advances them by `dt` and returns the commands."""

    def __init__(self, cfg: GaitConfig | None = None, positions: Sequence[float] | None = None,
                 swinging: Sequence[bool] | None = None) -> None:
        self.cfg = cfg if cfg is not None else GaitConfig()
        c = self.cfg
        pos = [1.0] * 6 if positions is None else [float(p) for p in positions]
        swg = [False] * 6 if swinging is None else [bool(b) for b in swinging]
        if len(pos) != 6 or len(swg) != 6:
            raise ValueError("positions and swinging need one entry per leg (L1 R1 L2 R2 L3 R3)")
        for p in pos:
            if not (math.isfinite(p) and c.posterior_limit <= p <= 1.0):
                raise ValueError(f"initial positions must be in [{c.posterior_limit}, 1], got {p}")
        self.position = np.array(pos, dtype=float)
        self.velocity = np.zeros(6)
        self.swing = np.array(swg, dtype=bool)
        self.liftoff = np.where(self.swing, self.position, 1.0)
        self.swing_time = np.zeros(6)  # time since lift-off (swing legs)
        self.since_touchdown = np.full(6, math.inf)  # time since the last touch-down
        self.stance_start = self.position.copy()  # where the current stance began
        self.stalled = np.zeros(6, dtype=bool)
        self.pep = np.zeros(6)
        self.time = 0.0
        self._arrows = network()
        self._weights = {
            (1, False): c.m1_ipsi, (1, True): c.m1_contra,
            (2, False): c.m2_ipsi, (2, True): c.m2_contra,
            (3, False): c.m3_ipsi, (3, True): c.m3_contra,
        }
        # the arrows as `effective_peps` sums them, in order: (receiver, sender, mechanism, w);
        # an arrow of strength 0 adds exactly 0.0 to a PEP, so it is left out
        self._live = tuple((a.receiver, a.sender, a.mechanism, w) for a in self._arrows
                           if (w := self._strength(a)) != 0.0)
        self.pep = self.effective_peps()

    def _strength(self, arrow: Coupling) -> float:
        return self.cfg.m1_caudal if arrow.caudal else self._weights[(arrow.mechanism, arrow.contralateral)]

    # -- the mechanisms ------------------------------------------------------------------------

    def shift(self, arrow: Coupling) -> float:
        """What one arrow adds to its receiver's PEP now (anterior positive)."""
        c = self.cfg
        w = self._strength(arrow)
        j = arrow.sender
        if w == 0.0:
            return 0.0
        if arrow.mechanism == 1:
            return -w if self.swing[j] else 0.0
        if self.swing[j]:
            return 0.0
        if arrow.mechanism == 2:
            return w if self.since_touchdown[j] < c.m2_window_s else 0.0
        progress = 1.0 - float(self.position[j])
        ramp = (progress - c.m3_threshold) / (1.0 - c.m3_threshold)
        return w * min(max(ramp, 0.0), 1.0)

    def effective_peps(self) -> npt.NDArray[np.float64]:
        """Every leg's PEP (normalised), the nominal 0 shifted by all arrows into it."""
        return np.array(self._peps(self.swing.tolist(), self.since_touchdown.tolist(),
                                   self.position.tolist()))

    def _peps(self, swing: list[bool], since: list[float], position: list[float]) -> list[float]:
        """`effective_peps` on the state as lists: each arrow's `shift`, summed per receiver in
        the arrows' order (the same additions; the arrows that add 0.0 are skipped, which
        leaves every sum as it was), then the cap."""
        c = self.cfg
        window, theta = c.m2_window_s, c.m3_threshold
        pep = [0.0] * 6
        for r, j, mechanism, w in self._live:
            if mechanism == 1:
                if swing[j]:
                    pep[r] += -w
            elif not swing[j]:
                if mechanism == 2:
                    if since[j] < window:
                        pep[r] += w
                else:
                    ramp = ((1.0 - position[j]) - theta) / (1.0 - theta)
                    pep[r] += w * min(max(ramp, 0.0), 1.0)
        cap = 1.0 - c.min_stance
        return [min(p, cap) for p in pep]

    # -- the step ------------------------------------------------------------------------------

    def step(self, dt: float, stance_speed: float,
             touched_down: Sequence[bool] | None = None) -> tuple[LegCommand, ...]:
        """Advance by `dt` (s) with the body moving at `stance_speed` (m/s, >= 0) along the step
        axis; `touched_down[i]` reports ground contact of leg i (None: no sensing, swings end
        at the AEP on time)."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be > 0, got {dt}")
        if not (stance_speed >= 0.0 and math.isfinite(stance_speed)):
            raise ValueError(f"stance_speed must be >= 0, got {stance_speed}")
        contact = [False] * 6 if touched_down is None else [bool(b) for b in touched_down]
        if len(contact) != 6:
            raise ValueError("touched_down needs one entry per leg")
        c = self.cfg
        rate = stance_speed / c.stance_length_m  # normalised units per second
        self.time += dt
        # the state as lists for the loops (numpy's scalar indexing costs more than the
        # arithmetic), written back to the arrays at the end; the same float operations
        pos, vel, swing = self.position.tolist(), self.velocity.tolist(), self.swing.tolist()
        liftoff, swing_time = self.liftoff.tolist(), self.swing_time.tolist()
        start = self.stance_start.tolist()
        since = [s + dt for s in self.since_touchdown.tolist()]
        stalled = self.stalled.tolist()
        duration, limit = c.swing_duration_s, c.posterior_limit
        for i in range(6):
            if swing[i]:
                swing_time[i] += dt
                tau = swing_time[i] / duration
                if tau >= 1.0 or (contact[i] and tau >= EARLY_TOUCHDOWN):
                    profile, _ = min_jerk(tau)
                    landed = liftoff[i] + (1.0 - liftoff[i]) * profile
                    pos[i] = 1.0 if tau >= 1.0 else landed  # on time: exactly the AEP
                    # the touch-down
                    swing[i] = False
                    swing_time[i] = 0.0
                    since[i] = 0.0
                    start[i] = pos[i]
                    vel[i] = 0.0
                else:
                    profile, dprofile = min_jerk(tau)
                    span = 1.0 - liftoff[i]
                    pos[i] = liftoff[i] + span * profile
                    vel[i] = span * dprofile / duration
            else:
                moved = pos[i] - rate * dt
                stalled[i] = moved < limit
                pos[i] = max(moved, limit)
                vel[i] = 0.0 if stalled[i] else -rate
        pep = self._start_swings(pos, vel, swing, liftoff, swing_time, since, stalled)
        self.position[:], self.velocity[:], self.swing[:] = pos, vel, swing
        self.liftoff[:], self.swing_time[:], self.stance_start[:] = liftoff, swing_time, start
        self.since_touchdown[:], self.stalled[:] = since, stalled
        self.pep = np.array(pep)
        return self._commands(pos, vel, swing, liftoff, swing_time, start, stalled, pep)

    @staticmethod
    def _furthest_over(swing: list[bool], pos: list[float], pep: list[float]) -> int:
        """The stance leg furthest past its PEP (ties: the lowest index), -1 if none is."""
        best, leg = -math.inf, -1
        for i in range(6):
            if not swing[i] and pos[i] <= pep[i] and pep[i] - pos[i] > best:
                best, leg = pep[i] - pos[i], i
        return leg

    def _start_swings(self, pos: list[float], vel: list[float], swing: list[bool], liftoff: list[float],
                      swing_time: list[float], since: list[float], stalled: list[bool]) -> list[float]:
        """Lift the legs past their PEPs one at a time (module doc), in the lists; returns the
        PEPs after the last start."""
        while True:
            pep = self._peps(swing, since, pos)
            i = self._furthest_over(swing, pos, pep)
            if i < 0:
                return pep
            swing[i] = True
            swing_time[i] = 0.0
            liftoff[i] = pos[i]
            stalled[i] = False
            vel[i] = 0.0

    def commands(self) -> tuple[LegCommand, ...]:
        return self._commands(self.position.tolist(), self.velocity.tolist(), self.swing.tolist(),
                              self.liftoff.tolist(), self.swing_time.tolist(), self.stance_start.tolist(),
                              self.stalled.tolist(), self.pep.tolist())

    def _commands(self, pos: list[float], vel: list[float], swing: list[bool], liftoff: list[float],
                  swing_time: list[float], start: list[float], stalled: list[bool],
                  pep: list[float]) -> tuple[LegCommand, ...]:
        c = self.cfg
        length = c.stance_length_m
        out = []
        for i, name in enumerate(LEGS):
            if swing[i]:
                tau = min(swing_time[i] / c.swing_duration_s, 1.0)
                phase = 0.5 + 0.5 * min(tau, 0.999999)
            else:
                tau = 0.0
                span = start[i] - pep[i]
                done = (start[i] - pos[i]) / span if span > 1e-9 else 1.0
                phase = 0.5 * min(max(done, 0.0), 0.999999)
            out.append(_leg_command({
                "leg": name, "swing": swing[i], "phase": phase, "position": pos[i], "velocity": vel[i],
                "target_m": (pos[i] - 0.5) * length, "velocity_m_s": vel[i] * length, "pep": pep[i],
                "swing_progress": tau, "liftoff": liftoff[i], "stalled": stalled[i],
            }))
        return tuple(out)


def _leg_command(fields: dict[str, object]) -> LegCommand:
    """`LegCommand(**fields)` (every field, already of its type) without the frozen dataclass's
    __init__, which sets each of the eleven fields through object.__setattr__: six commands a
    period cost more than the step's arithmetic. The instance is the dataclass's all the same
    (its equality, hash, repr and frozenness)."""
    command = object.__new__(LegCommand)
    command.__dict__.update(fields)
    return command


def simulate(net: CruseNetwork, duration_s: float, dt: float, stance_speed: float
             ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Run `net` for `duration_s`; return the times and the swing flags (steps x 6)."""
    n = round(duration_s / dt)
    times = np.empty(n)
    swing = np.empty((n, 6), dtype=bool)
    for k in range(n):
        net.step(dt, stance_speed)
        times[k] = net.time
        swing[k] = net.swing
    return times, swing
