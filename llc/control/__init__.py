"""The LLC's local joint control: valve curves and the spring-like joint law.

Functional core only: no I/O on the tick path, no dependency on the simulator. The moment
arm of each joint's linkage is injected, so the same law runs on the simulated robot and on
hardware.
"""
