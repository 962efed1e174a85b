"""Simulated plants behind the HAL.

`valve` is the seed's electromechanical valve model (Figure 36), reusable by any plant;
`bench_plant` is the Figure 37 test bench (one antagonistic cylinder pair moving a damped
mass per joint); `bench_hal` puts that bench behind the HAL as the `bench` backend.
"""
