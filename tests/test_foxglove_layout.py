"""The Foxglove layout under deploy/foxglove/ references only topics and fields that exist, so a
renamed field or topic fails here rather than leaving an empty panel in the app."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from mcaplog import topics as T

LAYOUT = Path(__file__).resolve().parent.parent / "deploy" / "foxglove" / "robot3_layout.json"
# Config keys whose value is a message path (a topic, optionally followed by fields).
PATH_KEYS = {"value", "topicPath", "topicToRender", "diffTopicPath", "timestampPath", "xValuePath"}
# Foxglove's message path, as far as we use it: topic, then .field or [index] steps.
MESSAGE_PATH = re.compile(r"(?P<topic>/[A-Za-z0-9_/]+)(?P<rest>(?:\.[A-Za-z_]\w*|\[\d+\])*)")
STEP = re.compile(r"\.(?P<field>[A-Za-z_]\w*)|\[(?P<index>\d+)\]")


def _layout() -> dict[str, Any]:
    return dict(json.loads(LAYOUT.read_text()))


def _paths(node: Any) -> list[str]:
    found: list[str] = []
    if isinstance(node, dict):
        for key, value in node.items():
            if key in PATH_KEYS and isinstance(value, str) and value:
                found.append(value)
            else:
                found += _paths(value)
    elif isinstance(node, list):
        for item in node:
            found += _paths(item)
    return found


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_has_the_export_shape() -> None:
    doc = _layout()
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(doc)
    panels = _leaves(doc["layout"])
    assert len(panels) == len(set(panels))
    assert set(panels) == set(doc["configById"])  # every panel placed, none placed without a config
    for panel_id in panels:
        assert re.fullmatch(r"[A-Za-z0-9]+![a-z0-9]+", panel_id), panel_id


def test_layout_covers_the_issue() -> None:
    paths = _paths(_layout()["configById"])
    topics = {MESSAGE_PATH.fullmatch(p).group("topic") for p in paths}  # type: ignore[union-attr]
    assert {"/llc/joints", "/sim/joints", "/sim/body", "/llc/status", "/hlc/state",
            "/llc/events", "/hlc/events"} <= topics
    kinds = {panel_id.split("!")[0] for panel_id in _layout()["configById"]}
    assert {"Plot", "StateTransitions", "RawMessages", "RosOut"} <= kinds


@pytest.mark.parametrize("path", _paths(_layout()["configById"]))
def test_every_path_exists_in_our_schemas(path: str) -> None:
    match = MESSAGE_PATH.fullmatch(path)
    assert match, f"{path!r} is not a message path this test understands"
    topic = T.BY_NAME.get(match.group("topic"))
    assert topic is not None, f"{path!r}: no topic {match.group('topic')!r} in mcaplog.topics"
    steps = list(STEP.finditer(match.group("rest")))
    if not steps:
        return
    assert steps[0].group("field"), f"{path!r}: a topic's message is not an array"
    name = steps[0].group("field")
    if topic.message is not None:
        fields = {f.name: f for f in topic.message.fields}
        assert name in fields, f"{path!r}: {topic.schema_name} has no field {name!r}"
        indexed = len(steps) > 1 and steps[1].group("index") is not None
        assert indexed == (fields[name].length is not None), \
            f"{path!r}: index a field exactly when it is an array"
    else:
        assert topic.json_schema is not None
        props = topic.json_schema["properties"]
        assert name in props, f"{path!r}: {topic.schema_name} has no field {name!r}"


def test_log_panels_show_foxglove_logs() -> None:
    for panel_id, config in _layout()["configById"].items():
        if panel_id.startswith("RosOut!"):
            assert T.BY_NAME[config["topicToRender"]].schema_name == "foxglove.Log"
