"""Marks shared by several test modules."""

from __future__ import annotations

import pytest

# The tests that run the daemons on the wall clock, one at a time across the xdist workers
# (addopts: --dist loadgroup). Each such LLC pins its tick thread to one CPU at SCHED_FIFO and
# spins there (the deployed CPU plan, docs/DEPLOY.md); two at once share that CPU, so each
# runs late and long: two simulated plants starved each other (a plant 500 ms stale under CI,
# run 51), and the kill -9 staging took 19 s beside another such test against 10 s alone. A
# test on the wall clock spends CPU for as long as it lasts, so running them side by side
# cost the suite the CPU the other worker's tests needed.
WALL_CLOCK_DAEMONS = pytest.mark.xdist_group("wall_clock_daemons")
