"""Each foot's load from its leg's strain gages, as the HLC reads them in the sensor frame.

The gages (`robot.strain`, docs/ROBOT.md "Strain calibration") read, per leg,

    counts = mid + C f,   C = (mid / full_scale_n) M,   mid = (2^bits - 1) / 2,

f the force the ground (or a step) pushes on the foot, in the leg frame (fixed to the coxa). The
HLC inverts C once, f = C^-1 (counts - mid), with the robot's calibration — the same numbers
the LLC's load feedback inverts (`llc.control.strain`), which the HLC may not import (the
layers: the HLC and the LLC share the config, not code). The load is f_z, the force up the
coxa: the support the foot gives (the leg's vertical, as the LLC's load feedback takes it). Not
|f|: a swinging foot stubbed against a step's riser is pushed back, not up (measured on the
terrain: 10-34 N backwards, under 9 N up), and must not read as landed.

A foot is *loaded* when its load is at least `hlc.gait.touchdown_force_n`: the gait's early
touch-down (`hlc.behaviours.GaitBehaviour`) and the estimate's footholds (`hlc.posture.estimate`,
a foot registered where it is when it lands) both read it. Pure: no I/O.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from config.schema import RobotConfig

Array = npt.NDArray[np.float64]


class FootLoads:
    """Counts -> each leg's foot force (leg frame, N) and its support load, legs in config order."""

    def __init__(self, robot: RobotConfig) -> None:
        self.mid = robot.adc.max_count / 2.0
        strain = robot.strain
        counts_per_n = (self.mid / strain.full_scale_n) * np.array(strain.matrix, dtype=np.float64)
        self.inverse = np.linalg.inv(counts_per_n)  # N per count
        self.channels = np.array([leg.strain_channels for leg in robot.legs], dtype=np.intp)  # (legs, 3)

    def forces(self, counts: npt.ArrayLike) -> Array:
        """(legs, 3) foot forces in each leg's frame (N) from a sensor frame's counts."""
        raw = np.asarray(counts, dtype=np.float64)[self.channels] - self.mid  # (legs, 3)
        result: Array = raw @ self.inverse.T
        return result

    def loads(self, counts: npt.ArrayLike) -> Array:
        """(legs,) each foot's support load, f_z up its coxa (N)."""
        result: Array = self.forces(counts)[:, 2].copy()
        return result
