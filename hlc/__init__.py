"""The high-level controller: the HLC daemon (`hlc.daemon`) and its scenarios over the link —
open-loop duties (`hlc.scenarios`) and the posture scenarios (`hlc.posture_scenarios`: stand,
shove, payload, airwalk, walk), which run `hlc.controller` (posture control `hlc.posture`,
inverse kinematics `hlc.ik`, gait `hlc.gait`, behaviours `hlc.behaviours`).
"""
