"""Marks shared by several test modules."""

from __future__ import annotations

import pytest

# One at a time across the xdist workers (addopts: --dist loadgroup): two simulated plants at the
# same SCHED_FIFO priority on one CPU starve each other (a plant 500 ms stale under CI, run 51,
# when the suite ran two real-time simulations side by side).
REALTIME_PLANT = pytest.mark.xdist_group("realtime_plant")
