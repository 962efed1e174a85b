"""Simulated plants behind the HAL.

`valve` is the seed's electromechanical valve model (Figure 36), reusable by any plant;
`rig_plant` is the Figure 37 test rig (one antagonistic cylinder pair moving a damped
mass per joint); `rig_hal` puts that rig behind the HAL as the `rig` backend.
"""
