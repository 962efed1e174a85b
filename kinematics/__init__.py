"""Robot 3's description for the controllers and the simulator alike, with no MuJoCo in it.

- `kinematics.geometry`: the leg geometry (shoulders, segment lengths, femur offset), the
  joint kinds and axes and the standing pose; `sim_backend.mechanics` builds its MJCF from
  these, so the model the simulator runs and the one the controllers compute with are one.
- `kinematics.legs`: forward kinematics and the foot Jacobian of every leg (`LegKinematics`).
- `kinematics.linkage`: the cylinder linkages (`Transmissions`: piston position and moment
  arm r(q) of each joint).

docs/ROBOT.md describes all of it.
"""
