"""Compile every numba kernel ahead of use: `python -m tools.precompile [PART ...]`.

numba compiles a kernel the first time a process calls it and caches the machine code beside
its module (`cache=True`); later processes load it in a fraction of a second. On a fresh
install the first compile of each part takes seconds (here: the IK about 17 s, the plant and
the posture control about 12 s), and every process that starts before the cache is written
compiles again. The test session runs this once before its workers start (tests/conftest.py),
the two parts side by side; a deployment may run it once after installing.

The parts build the objects whose construction compiles their kernels (they compile when
built, never in a tick or a period), on the packaged config.
"""

from __future__ import annotations

import sys
from collections.abc import Callable


def _ik() -> None:
    import numpy as np

    from config import load_config
    from hlc.ik.strain_energy import leg_models, quasi_static
    from hlc.ik.tracker import BodyIK
    from hlc.posture.estimate import standing_angles
    from kinematics.legs import LegKinematics

    cfg = load_config()
    kin = LegKinematics(cfg.robot)
    q0 = np.array(standing_angles(kin))
    BodyIK.for_robot(cfg.robot, kin.joint_index, q0)  # the run-time tracker
    leg = leg_models(cfg.robot)[kin.legs[0]]
    quasi_static(leg, leg.fk(leg.q_mr))  # the offline Newton and the quasi-static simulation


def _plant_and_posture() -> None:
    from config import load_config
    from hlc import scale_kernels
    from hlc.posture.foot_forces import PostureController
    from sim_backend.mechanics import Mechanics
    from sim_backend.pneumatics import Pneumatics
    from sim_backend.sensors import Sensors
    from sim_backend.sim_hal import SimHal

    cfg = load_config()
    Pneumatics.from_config(cfg)  # the air, the valve edge and the linkage
    Mechanics.from_config(cfg)  # the strain gages' leg frames
    Sensors.from_config(cfg)  # every plain channel's counts at once
    SimHal(cfg)  # the truth row
    PostureController(cfg.robot)  # the force distribution, the estimate and the legs' chain
    scale_kernels.compile_now()  # the HLC controller's pot counts and set-point counts


PARTS: dict[str, Callable[[], None]] = {"ik": _ik, "plant": _plant_and_posture}


def main(argv: list[str]) -> int:
    names = argv or list(PARTS)
    unknown = [n for n in names if n not in PARTS]
    if unknown:
        print(f"precompile: unknown part(s) {', '.join(unknown)}; the parts: {', '.join(PARTS)}",
              file=sys.stderr)
        return 2
    for name in names:
        PARTS[name]()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
