"""docs/messages.md: its generated sections match the message models exactly, and its
hand-written key table names every key the layout spells."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
from pathlib import Path

from fleet.keys import FleetKeys
from fleet.messages import MESSAGE_TYPES, RobotState, SimClock
from fleet.messages_doc import (
    MESSAGES,
    REGENERATE,
    field_comments,
    render_limits,
    render_messages,
    rewrite,
    stale_sections,
    type_of,
    unit_of,
)

DOC_PATH = Path(__file__).resolve().parents[2] / "docs" / "messages.md"


def test_the_generated_sections_are_the_rendered_models():
    document = DOC_PATH.read_text(encoding="utf-8")
    assert stale_sections(document) == [], f"docs/messages.md is stale; run: {REGENERATE}"


def test_the_module_rewrites_the_same_sections_in_another_process(tmp_path):
    # nothing drawn at start-up (the process's session id) may reach the document
    from fleet.messages import PROCESS_SESSION_ID

    assert PROCESS_SESSION_ID not in render_limits() + render_messages()
    copy = tmp_path / "messages.md"
    copy.write_text(DOC_PATH.read_text(encoding="utf-8").replace("| `seq` |", "| `sequence` |"))
    assert stale_sections(copy.read_text(encoding="utf-8")) == [MESSAGES[0]]  # spoilt
    subprocess.run([sys.executable, "-m", "fleet.messages_doc", str(copy)], check=True)
    assert copy.read_text(encoding="utf-8") == DOC_PATH.read_text(encoding="utf-8")
    rewrite(copy)  # in this process: the same again
    assert copy.read_text(encoding="utf-8") == DOC_PATH.read_text(encoding="utf-8")


def test_every_message_has_a_section_with_its_key_and_every_field():
    document = "\n" + render_messages()
    for model in MESSAGE_TYPES:
        section = document.split(f"\n### {model.__name__}\n", 1)[1].split("\n### ", 1)[0]
        assert f"Key `{model.key_template}`" in section
        assert f"`{model.encoding()}`" in section
        for name in model.model_fields:
            assert f"| `{name}` |" in section, (model.__name__, name)


def test_every_key_the_layout_spells_is_in_the_key_table():
    keys = FleetKeys("fleetx")
    spelled = []
    for name, member in inspect.getmembers(FleetKeys):
        if name.startswith("_") or name in ("robot_of", "recorded_patterns"):
            continue
        if isinstance(member, property):
            spelled.append(getattr(keys, name))
        elif callable(member):
            spelled.append(getattr(keys, name)("robotx"))
    templates = [
        key.replace("fleet/fleetx", "fleet/{fleet_id}").replace("robotx", "{robot_id}")
        for key in spelled
        if "*" not in key
    ]
    table = DOC_PATH.read_text(encoding="utf-8").split("## Keys", 1)[1].split("\n## ", 1)[0]
    assert len(templates) >= 12
    for template in templates:
        assert f"| `{template}` |" in table, template
    for model in MESSAGE_TYPES:  # and each message's key with it, linked to its section
        assert f"| `{model.key_template}` | [{model.__name__}](#" in table, model.__name__


def test_comments_are_taken_from_the_field_and_the_lines_above_it():
    comments = field_comments(RobotState)
    assert comments["v_m_s"] == "commanded"
    # a comment above a group of fields covers each of them, up to one with its own comment
    assert comments["x_m"] == comments["bias_y_m"]
    assert "null while the pose is unknown" in comments["x_m"]
    assert comments["phase_rad"].startswith("about the target")
    assert "radius_m" not in comments
    assert field_comments(SimClock)["reported"].startswith("who reported tick k − 1")


def test_units_and_types():
    assert [unit_of(n) for n in ("x_m", "v_m_s", "w_rad_s", "theta_rad", "stamp_s")] == [
        "m",
        "m/s",
        "rad/s",
        "rad",
        "s",
    ]
    assert unit_of("loop_hz") == "Hz" and unit_of("seq") == "" and unit_of("session_id") == ""
    schema = RobotState.model_json_schema()["properties"]
    assert type_of(schema["stamp_s"]) == "number in 0..1e11"
    assert type_of(schema["x_m"]) == "number in -1e6..1e6 or null"
    assert type_of(schema["front_id"]) == "id or null"


def test_the_fleet_schema_example_matches_the_catalogue():
    from fleet.messages import schema_catalogue

    catalogue = json.loads(json.dumps(schema_catalogue()))
    assert catalogue["RobotState"]["key"] == "fleet/{fleet_id}/robot/{robot_id}/state"
    assert '{"RobotState": {"key": "fleet/{fleet_id}/robot/{robot_id}/state"' in (
        DOC_PATH.read_text(encoding="utf-8")
    )
