"""Run-time inverse kinematics through the trained network of section 5.7, as Robot 3 had it.

The seed's robot took its joint set-points from the networks ("the neural-networks supplying
joint-space set-points for local position control loops", section 5.9): one evaluation of Eq.
(55) per leg and period, no iteration, no state. `NetworkBodyIK` is that, behind the same
interface as the exact tracker (`hlc.ik.tracker.BodyIK`), chosen by `hlc.ik.runtime =
"network"` with `hlc.ik.weights` naming a `robot3 ik train` file (the packaged config's: the
network shipped beside it, `config/robot3_ik.json`), refused when trained for other legs:

    q_l = clip(net_l(p_l), lower_l, upper_l)       every leg l, body-frame foot target p_l

The clip is there because the network extrapolates outside its table's workspace and the LLC
must never be asked for a set-point beyond a joint's range. What it costs: the network's own
foot error (`robot3 ik eval`: about a millimetre in the walking workspace, more at its fringe)
against the tracker's 1e-7 m, for a fraction of the tracker's time (`robot3 bench hlc`
measures both). A target counts as reached when the clipped posture's foot is within
`REACH_TOL_M` of it; `misses` counts the others (e.g. a target outside the table's box).

Pure numpy, deterministic, no I/O (the file is read once, by `for_robot`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from config.schema import RobotConfig
from hlc.ik.network import IKNetwork, check_trained_for, load
from hlc.ik.strain_energy import LegModel, leg_models
from hlc.ik.tracker import TrackResult

Array = npt.NDArray[np.float64]
REACH_TOL_M = 3e-3  # the network's worst foot error over its circle test is of this order


class NetworkBodyIK:
    """(legs, 3) body-frame foot targets -> config-order joint angles, through each leg's network."""

    def __init__(self, models: dict[str, LegModel], nets: dict[str, IKNetwork],
                 joint_index: Sequence[Sequence[int]], q0: npt.ArrayLike) -> None:
        missing = [name for name in models if name not in nets]
        if missing:
            raise ValueError(f"no IK network for leg {', '.join(missing)}")
        self.models = list(models.values())
        self.nets = [nets[name] for name in models]
        self.index = [list(ix) for ix in joint_index]
        self.q = np.asarray(q0, dtype=np.float64).copy()
        self.misses = 0

    @classmethod
    def for_robot(cls, robot: RobotConfig, weights: str, joint_index: Sequence[Sequence[int]],
                  q0: npt.ArrayLike) -> NetworkBodyIK:
        """Reads and checks `weights` against the robot's legs: their joints, the joint range and
        the rest of the leg model (geometry, stiffnesses: `network.leg_record`) each network was
        trained for (NetworkFileError naming the file, the leg and what differs). Only here, so
        the tracker runtime never reads the file."""
        models = leg_models(robot)
        nets = load(weights, expect_kinds={name: m.kinds for name, m in models.items()})
        check_trained_for(weights, nets, models)
        return cls(models, nets, joint_index, q0)

    def reset(self, q: npt.ArrayLike) -> None:
        self.q = np.asarray(q, dtype=np.float64).copy()  # stateless: kept only for `solve`'s output

    def solve(self, feet: npt.ArrayLike,
              legs: Sequence[int] | None = None) -> tuple[Array, list[TrackResult]]:
        """Joint angles for foot targets `feet` (legs, 3); with `legs`, only those legs move."""
        feet = np.asarray(feet, dtype=np.float64)
        results = []
        for i in range(len(self.models)) if legs is None else legs:
            leg, target = self.models[i], feet[i]
            if not np.all(np.isfinite(target)):
                raise ValueError(f"{leg.name}: foot target must be finite, got {target.tolist()}")
            q = np.clip(self.nets[i].forward(target), leg.lower, leg.upper)
            error = float(np.linalg.norm(leg.fk(q) - target))
            reached = error <= REACH_TOL_M
            if not reached:
                self.misses += 1
            held = tuple(bool(v) for v in (q <= leg.lower) | (q >= leg.upper))
            self.q[self.index[i]] = q
            results.append(TrackResult(q, error, reached, held))
        return self.q.copy(), results
