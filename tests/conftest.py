"""Test-wide settings. Hypothesis runs derandomized by default, so the README's test command
(and CI) sees the same examples every run; `pytest --hypothesis-profile=explore` draws fresh
random examples to look for new failures (run it when changing a property-tested core).
Neither has a deadline: how long an example takes is the machine's load, not the property."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings

# Bytecode, kept. An environment may set PYTHONDONTWRITEBYTECODE (this machine's CI shell does):
# then every daemon a test starts compiles the project's modules from source again (0.15-0.3 s
# of each start-up, measured on `robot3 llc`), and each pytest-xdist worker re-runs the
# assertion rewriting of every test file (about 5 s of collection). The .pyc files go to the
# checkout's __pycache__ directories (ignored by git), as they do in a user's own runs.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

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


@dataclass(frozen=True)
class RealTimeRun:
    """One `robot3 sim` on the wall clock (`realtime_stand`): its log and its summary."""

    log: Path
    stdout: str
    summary: dict[str, Any]


@pytest.fixture(scope="session")
def realtime_stand(tmp_path_factory: pytest.TempPathFactory) -> RealTimeRun:
    """`robot3 sim --scenario stand --duration 3 --log DIR --json` on the wall clock (relay,
    plant, LLC and HLC processes), as a user runs it, once for the tests that read what such a
    run prints and logs (tests/test_daemons.py, test_log_integration.py, test_commits.py). Each
    of them used to start its own: four runs, 27 s of the suite's serial wall-clock group. The
    users must be WALL_CLOCK_DAEMONS tests, so they share the one worker that runs the group
    (a session fixture is per worker) and no other daemons run beside this one."""
    log = tmp_path_factory.mktemp("realtime") / "stand"
    argv = [sys.executable, "-m", "tools.cli", "sim", "--duration", "3", "--json", "--scenario", "stand",
            "--log", str(log)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0, done.stderr
    return RealTimeRun(log, done.stdout, json.loads(done.stdout.strip().splitlines()[-1]))
