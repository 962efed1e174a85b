"""Each foot's load from its leg's strain gages, as the HLC reads them in the sensor frame.

The gages (`robot.strain`, docs/ROBOT.md "Strain calibration") read, per leg,

    counts = mid + C f,   C = (mid / full_scale_n) M,   mid = (2^bits - 1) / 2,

f the force the ground (or a step) pushes on the foot, in the leg frame (fixed to the coxa). The
HLC inverts C once, f = C^-1 (counts - mid), with the robot's calibration — the same numbers
the LLC's load feedback inverts (`llc.control.strain`), which the HLC may not import (the
layers: the HLC and the LLC share the config, not code). The load is |f|: a magnitude needs no
frame, so the body-coxa angles do not enter.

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
    """Counts -> each leg's foot force (leg frame, N) and its magnitude, legs in config order."""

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
        """(legs,) |f| per foot (N)."""
        result: Array = np.linalg.norm(self.forces(counts), axis=1)
        return result
