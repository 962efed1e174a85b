"""Inverse kinematics of Robot 3's legs by minimum actuator strain energy (seed chapter 5).

- `hlc.ik.equilibrium`: the formulation's algebra, any limb: joint stiffnesses scaled by joint
  range (section 5.5), the foot force of an equilibrium (Eq. 51), the residual of the
  equilibrium Eq. (25), the correction matrix Gamma (Eq. 47), the MMP pseudoinverse (Eq. 46),
  the quasi-static rate with joint limits (Eqs. 38, 40).
- `hlc.ik.srm`: the seed's simple redundant manipulator (section 5.4, Figures 14-17): its loci
  and the methods the seed compares.
- `hlc.ik.strain_energy`: Robot 3's legs (`LegModel`): the quasi-static method with joint limits
  (Eqs. 37-40) and the exact MMP method (Eqs. 46-51); rear legs (3 DOF, not redundant) in
  closed form.

Pure numpy; nothing here talks to a daemon.
"""
