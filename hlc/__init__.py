"""The high-level controller: posture control, inverse kinematics, gait.

Arrives with issue 7; the package exists now so the layout and the import paths are fixed.
"""
