"""Run-time inverse kinematics: every leg's minimum strain energy posture, warm-started each period.

The offline methods (`strain_energy.quasi_static`, `strain_energy.mmp`, the tables) solve one
target from the unloaded posture; a walking controller asks for a foot target a few millimetres
from the last one, 80 times a second. `LegTracker` continues from its previous solution: the
exact equilibrium of Eqs. (25)-(26) over the free joints (`strain_energy.newton_equilibrium`,
the Newton solve MMP uses for its corrections), so a target path traced slowly stays on the
primary locus as MMP's does, with the joint limits handled the way the quasi-static method's
Eq. (40) does — a joint that would leave its range is held at the limit and the others solve
the equilibrium without it. A held joint is released once the equilibrium's generalised force
on it points back into the range (the KKT sign), or the solution without it stays inside.

A target that cannot be reached inside the limits (beyond the leg's reach) gets the nearest
posture the position-only least-squares Newton finds inside them; `reached` says which, and
`LegTracker.misses` counts them. The solve is compiled (`hlc.ik.compiled.track`: the same
arithmetic as `LegTracker.solve_reference`, which spells it out in numpy on
`strain_energy.newton_equilibrium_reference`, the numpy spelling of the offline methods' Newton).
Deterministic, no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from config.schema import RobotConfig
from hlc.ik import compiled
from hlc.ik.equilibrium import Array, foot_force
from hlc.ik.strain_energy import LegModel, leg_models, newton_equilibrium_reference

REACH_TOL_M = 5e-4  # a solve this close to its target counts as reached
NEWTON_ITERS = 6  # per solve: a warm start converges in 2-4


@dataclass(frozen=True, slots=True)
class TrackResult:
    q: Array  # the leg's joint angles, chain order (rad)
    error_m: float  # |p(q) - target|
    reached: bool
    held: tuple[bool, ...]  # joints held at a limit


class LegTracker:
    """One leg's warm-started minimum strain energy IK (see the module doc)."""

    def __init__(self, leg: LegModel, q0: npt.ArrayLike | None = None) -> None:
        self.leg = leg
        self.q = np.clip(leg.q_mr if q0 is None else np.asarray(q0, dtype=np.float64), leg.lower, leg.upper)
        self.force = foot_force(leg.jacobian(self.q), leg.k, self.q - leg.q_mr)
        self.held = np.zeros(leg.n, dtype=bool)
        self.misses = 0
        self._slots, self._geom = leg.chain_arrays
        self._q_mr = leg.q_mr
        # one solve on copies, so that numba compiles (or loads its cache) here, not in the
        # HLC's first period: seconds on a fresh install, 0.1 s from the cache
        compiled.track(self.q.copy(), self.force.copy(), self.held.copy(), self._slots, self._geom, leg.k,
                       self._q_mr, leg.lower, leg.upper, np.zeros(3), 1e-7, NEWTON_ITERS, REACH_TOL_M)

    def reset(self, q: npt.ArrayLike) -> None:
        """Continue from posture `q` (e.g. the measured joint angles)."""
        leg = self.leg
        self.q = np.clip(np.asarray(q, dtype=np.float64), leg.lower, leg.upper)
        self.held[:] = False
        self.force = foot_force(leg.jacobian(self.q), leg.k, self.q - leg.q_mr)

    def solve(self, target: npt.ArrayLike) -> TrackResult:
        leg = self.leg
        p_d = np.asarray(target, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(p_d)):
            raise ValueError(f"{leg.name}: foot target must be finite, got {p_d.tolist()}")
        q, force, held, error, reached = compiled.track(
            self.q, self.force, self.held, self._slots, self._geom, leg.k, self._q_mr, leg.lower, leg.upper,
            p_d, 1e-7, NEWTON_ITERS, REACH_TOL_M)
        return self._adopt(q, force, held, float(error), bool(reached))

    def _adopt(self, q: Array, force: Array, held: npt.NDArray[np.bool_], error: float,
               reached: bool) -> TrackResult:
        """A compiled solve's outcome (`solve`, `BodyIK`'s all-legs call) as this tracker's state."""
        if not reached:
            self.misses += 1
        self.q, self.force, self.held = q, force, held
        return TrackResult(q.copy(), error, reached, tuple(held.tolist()))

    def solve_reference(self, target: npt.ArrayLike) -> TrackResult:
        """`solve` in numpy (the Newton of `strain_energy`, the steps spelled out): the
        reference the compiled `track` is held to (tests/test_ik_compiled.py)."""
        leg = self.leg
        p_d = np.asarray(target, dtype=np.float64).reshape(3)
        lo, hi = leg.lower, leg.upper
        self._release()
        q, force, held = self.q, self.force, self.held.copy()
        for _ in range(leg.n):
            q_try, f_try, _ = newton_equilibrium_reference(leg, p_d, q, force, ~held, 1e-7,
                                                           iters=NEWTON_ITERS)
            if not np.all(np.isfinite(q_try)):
                break
            out = ~held & ((q_try < lo) | (q_try > hi))
            if not out.any():
                q, force = q_try, f_try
                break
            held |= out  # Eq. (40): stop the joints that would leave their range
            q = q_try.copy()
            q[held] = np.clip(q[held], lo[held], hi[held])
        q = np.clip(q, lo, hi)
        error = float(np.linalg.norm(leg.fk(q) - p_d))
        reached = error <= REACH_TOL_M
        if not reached:
            q = self._nearest_inside(p_d, q)
            error = float(np.linalg.norm(leg.fk(q) - p_d))
            reached = error <= REACH_TOL_M
            if not reached:
                self.misses += 1
            force = foot_force(leg.jacobian(q), leg.k, q - leg.q_mr)
        self.q, self.force, self.held = q, force, held
        return TrackResult(q.copy(), error, reached, tuple(bool(h) for h in held))

    def _release(self) -> None:
        """Free the held joints the equilibrium no longer pushes against their limit."""
        if not self.held.any():
            return
        leg, q = self.leg, self.q
        gen = leg.jacobian(q).T @ self.force - leg.k * (q - leg.q_mr)
        at_hi = q >= leg.upper - 1e-9
        inward = np.where(at_hi, gen < 0.0, gen > 0.0)
        self.held &= ~inward

    def _nearest_inside(self, p_d: Array, q: Array, iters: int = 20) -> Array:
        """Position-only damped least squares inside the limits (no redundancy resolution)."""
        leg = self.leg
        q = q.copy()
        for _ in range(iters):
            e = p_d - leg.fk(q)
            if float(np.linalg.norm(e)) < 1e-7:
                break
            jac = leg.jacobian(q)
            step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), e)
            q = np.clip(q + step, leg.lower, leg.upper)
        return q


class BodyIK:
    """A `LegTracker` per leg: (legs, 3) body-frame foot targets -> config-order joint angles."""

    def __init__(self, models: dict[str, LegModel], joint_index: Sequence[Sequence[int]],
                 q0: npt.ArrayLike) -> None:
        q0 = np.asarray(q0, dtype=np.float64)
        self.index = [list(ix) for ix in joint_index]
        self.trackers = [LegTracker(m, q0[ix]) for m, ix in zip(models.values(), self.index, strict=True)]
        self.q = q0.copy()
        # every leg's constants padded to the widest leg, for `compiled.track_legs`
        legs, width = len(self.trackers), max(t.leg.n for t in self.trackers)
        self._joints = np.array([t.leg.n for t in self.trackers], dtype=np.int64)
        self._slots = np.zeros((legs, width), dtype=np.int64)
        self._geom = np.empty((legs, 6))
        self._k, self._q_mr = np.zeros((legs, width)), np.zeros((legs, width))
        self._lo, self._hi = np.zeros((legs, width)), np.zeros((legs, width))
        for i, t in enumerate(self.trackers):
            n = t.leg.n
            self._slots[i, :n], self._geom[i] = t._slots, t._geom
            self._k[i, :n], self._q_mr[i, :n] = t.leg.k, t.leg.q_mr
            self._lo[i, :n], self._hi[i, :n] = t.leg.lower, t.leg.upper
        self._width = width
        # the legs' state between all-legs solves, padded (`_solve_all`): the trackers' state
        # after a solve is views of copies of these rows, and a tracker whose state was replaced
        # since (its own `solve` or `reset`) is read back into them
        self._q_pad, self._force_pad = np.zeros((legs, width)), np.empty((legs, 3))
        self._held_pad = np.zeros((legs, width), dtype=np.bool_)
        self._given: list[tuple[Array, Array, npt.NDArray[np.bool_]] | None] = [None] * legs
        self._error, self._reached = np.empty(legs), np.empty(legs, dtype=np.bool_)
        self._pad_mask = np.zeros((legs, width), dtype=np.bool_)  # a leg's own entries
        for i, t in enumerate(self.trackers):
            self._pad_mask[i, : t.leg.n] = True
        self._flat_index = np.array([j for ix in self.index for j in ix], dtype=np.intp)  # the mask's order
        # compile (or load numba's cache) here, not in the HLC's first period: a solve on copies
        compiled.track_legs(np.zeros((legs, width)), np.zeros((legs, 3)),
                            np.zeros((legs, width), dtype=np.bool_), self._joints, self._slots,
                            self._geom, self._k, self._q_mr, self._lo, self._hi, np.zeros((legs, 3)),
                            1e-7, NEWTON_ITERS, REACH_TOL_M, np.empty(legs), np.empty(legs, dtype=np.bool_))

    @classmethod
    def for_robot(cls, robot: RobotConfig, joint_index: Sequence[Sequence[int]], q0: npt.ArrayLike) -> BodyIK:
        return cls(leg_models(robot), joint_index, q0)

    def reset(self, q: npt.ArrayLike) -> None:
        q = np.asarray(q, dtype=np.float64)
        for tracker, ix in zip(self.trackers, self.index, strict=True):
            tracker.reset(q[ix])
        self.q = q.copy()

    def solve(self, feet: npt.ArrayLike,
              legs: Sequence[int] | None = None) -> tuple[Array, list[TrackResult]]:
        """Joint angles for foot targets `feet` (legs, 3); with `legs`, only those legs move."""
        feet = np.asarray(feet, dtype=np.float64)
        if legs is None and feet.shape == (len(self.trackers), 3):
            return self._solve_all(feet)
        results = []
        for i in range(len(self.trackers)) if legs is None else legs:
            res = self.trackers[i].solve(feet[i])
            self.q[self.index[i]] = res.q
            results.append(res)
        return self.q.copy(), results

    def _solve_all(self, feet: Array) -> tuple[Array, list[TrackResult]]:
        """Every leg's `LegTracker.solve` in one compiled call (`compiled.track_legs`: the same
        `track` per leg, so the same answers), in place on the padded state (see `__init__`);
        the trackers' state put back as views of copies (one copy per array, not per leg: the
        per-leg slicing and copying was most of this call's cost)."""
        if not np.isfinite(feet).all():
            i = int(np.argmax(~np.isfinite(feet).all(axis=1)))
            name = self.trackers[i].leg.name
            raise ValueError(f"{name}: foot target must be finite, got {feet[i].tolist()}")
        q, force, held = self._q_pad, self._force_pad, self._held_pad
        for i, (t, given) in enumerate(zip(self.trackers, self._given, strict=True)):
            if given is None or t.q is not given[0] or t.force is not given[1] or t.held is not given[2]:
                n = t.leg.n
                q[i, :n], force[i], held[i, :n] = t.q, t.force, t.held
        error, reached = self._error, self._reached
        compiled.track_legs(q, force, held, self._joints, self._slots, self._geom, self._k, self._q_mr,
                            self._lo, self._hi, np.ascontiguousarray(feet), 1e-7, NEWTON_ITERS, REACH_TOL_M,
                            error, reached)
        # the trackers' state and the results' q: separate copies, as `_adopt`'s were
        q_state, f_state, h_state, q_out = q.copy(), force.copy(), held.copy(), q.copy()
        held_rows: list[list[bool]] = held.tolist()
        results = []
        for i, (t, err, ok) in enumerate(zip(self.trackers, error.tolist(), reached.tolist(), strict=True)):
            n = t.leg.n
            if not ok:
                t.misses += 1
            t.q, t.force, t.held = q_state[i, :n], f_state[i], h_state[i, :n]
            self._given[i] = (t.q, t.force, t.held)
            results.append(TrackResult(q_out[i, :n], err, ok, tuple(held_rows[i][:n])))
        self.q[self._flat_index] = q[self._pad_mask]
        return self.q.copy(), results
