"""Joint transmissions of the simulated plant: the cylinder linkages of `kinematics.linkage`
(moved there, unchanged, so that the LLC computes its moment arms from the same robot
description without depending on the simulator). `Transmissions` documents the linkage model
and its sign convention (positive force extends the cylinder, torque = force x r(q)).
"""

from __future__ import annotations

from kinematics.linkage import BASE_TO_CRANK as BASE_TO_CRANK
from kinematics.linkage import Transmissions as Transmissions
