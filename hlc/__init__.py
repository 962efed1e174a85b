"""The high-level controller. Today: the HLC daemon (`hlc.daemon`) and its scenarios
(`hlc.scenarios`: open-loop duty sweep and duty files) over the link. Posture control,
inverse kinematics and gait arrive with issue 7 as further scenarios.
"""
