"""Test-wide settings. Hypothesis runs derandomized by default, so the README's test command
(and CI) sees the same examples every run; `pytest --hypothesis-profile=explore` draws fresh
random examples to look for new failures (run it when changing a property-tested core).
Neither has a deadline: how long an example takes is the machine's load, not the property."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile("default")


def pytest_configure(config: pytest.Config) -> None:
    """Compile the numba kernels once, before any worker starts (tools/precompile.py): on a
    fresh checkout every pytest-xdist worker, and every daemon a test starts before the cache
    is written, would otherwise compile the same kernels again (measured: 158 -> 220 s of
    suite). The two parts compile side by side; a worker (PYTEST_XDIST_WORKER) finds the cache."""
    if "PYTEST_XDIST_WORKER" in os.environ:
        return
    from tools.precompile import PARTS

    root = Path(__file__).resolve().parent.parent
    jobs = [subprocess.Popen([sys.executable, "-m", "tools.precompile", part], cwd=root)
            for part in PARTS]
    failed = [part for part, job in zip(PARTS, jobs, strict=True) if job.wait() != 0]
    if failed:
        raise pytest.UsageError(f"tools.precompile failed for: {', '.join(failed)}")
