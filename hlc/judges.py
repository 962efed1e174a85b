"""Every posture scenario's judge by name: the base scenarios' (hlc/figures.py) and the
steering scenarios' (hlc/steer_figures.py, which build on the former's classes)."""

from __future__ import annotations

from hlc.figures import AirwalkJudge, Judge, PayloadJudge, ShoveJudge, WalkJudge
from hlc.posture_scenarios import PostureScenario
from hlc.steer_figures import STEER_JUDGES

JUDGES: dict[str, type[Judge]] = {"stand": Judge, "shove": ShoveJudge, "payload": PayloadJudge,
                                  "airwalk": AirwalkJudge, "walk": WalkJudge, **STEER_JUDGES}


def judge_for(scenario: PostureScenario, periods: int = 0) -> Judge:
    """The scenario's judge, its rows allocated for `periods` (more only if the run goes on)."""
    return JUDGES[scenario.name](scenario, periods)
