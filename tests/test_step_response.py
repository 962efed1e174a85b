"""The spring law closing the loop on the virtual Robot 3 (sim_backend/step_response.py)."""

from __future__ import annotations

import pytest

from config import load_config
from sim_backend.step_response import step_response

CFG = load_config(None, ["sim.suspended=true"])


def test_the_law_drives_the_plant_toward_a_step_and_back() -> None:
    up = step_response(CFG, stiffness=30.0, step_deg=10.0, after_s=0.5)
    assert up.rise_time_s is not None and up.rise_time_s < 0.2  # it gets there, and fast
    down = step_response(CFG, stiffness=30.0, step_deg=-10.0, after_s=0.5)
    assert min(down.angle_deg) < -9.0  # the flexor side drives it the other way
    assert down.rise_time_s is not None and down.rise_time_s < 0.2


def test_the_study_is_deterministic_and_refuses_unknown_joints() -> None:
    a = step_response(CFG, after_s=0.2)
    b = step_response(CFG, after_s=0.2)
    assert a.angle_deg == b.angle_deg
    with pytest.raises(ValueError, match=r"no joint 'L9\.ctf'"):
        step_response(CFG, joint="L9.ctf")
