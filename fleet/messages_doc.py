"""Renders docs/messages.md, the fleet's Zenoh messages, from the models in `fleet.messages`.

Field names, types, ranges, defaults and required fields come from each model's JSON
Schema (what `fleet schema` prints); a field's meaning from the schema's description
where it has one, else from the comment next to the field in the model's source. The test
suite compares the document with `render_messages_doc()`, so it cannot drift from the
code. Rewrite it after a change with
`uv run python -m fleet.messages_doc > docs/messages.md`.
"""

from __future__ import annotations

import ast
import inspect
import io
import json
import textwrap
import tokenize
import typing
from typing import Any

from pydantic import BaseModel

from fleet import defaults
from fleet.keys import ID_PATTERN, RESERVED_IDS
from fleet.messages import (
    ENCODING_PREFIX,
    MESSAGE_TYPES,
    PROCESS_SESSION_ID,
    SCHEMA_VERSION,
    FleetMessage,
)

REGENERATE = "uv run python -m fleet.messages_doc > docs/messages.md"

# Who puts and who takes each key: (key, what travels on it, published by, received by).
KEY_TABLE: tuple[tuple[str, str, str, str], ...] = (
    (
        "fleet/{fleet_id}/robot/{robot_id}/state",
        "RobotState",
        "`robot-agent`, every tick",
        "the other agents (neighbours), `ground-station monitor`, the recorder, "
        "`fleet sim-clock` (tick reports)",
    ),
    (
        "fleet/{fleet_id}/robot/{robot_id}/pose_fix",
        "PoseFix",
        "a motion-capture or UWB system; in simulation `fleet sim-clock --absolute-pose-hz`",
        "that robot's agent, the recorder",
    ),
    (
        "fleet/{fleet_id}/ground/target",
        "TargetState",
        "`ground-station run` (unless `--no-target`) or `ground-station target`, at the "
        "mission's `target_hz`",
        "the agents, the recorder, `fleet sim-clock` (tick reports)",
    ),
    (
        "fleet/{fleet_id}/ground/target_fix",
        "PositionFix",
        "a target tracker (nothing in this repository publishes it)",
        "`ground-station run --relay-fixes`, the recorder (`ground-station target --from KEY` "
        "relays fixes from any key)",
    ),
    (
        "fleet/{fleet_id}/ground/mission",
        "Mission",
        "`ground-station run`, when it starts with a mission and on every push; also its queryable",
        "the agents (query at start, then subscribe), `ground-station monitor`, "
        "`ground-station target` without `--mission` (query), the recorder",
    ),
    (
        "fleet/{fleet_id}/ground/mission_push",
        "queryable (a Mission as the query's payload)",
        "`ground-station mission push` asks",
        "`ground-station run` answers with the Mission it took, or an error text",
    ),
    (
        "fleet/{fleet_id}/ground/status",
        "FleetStatus",
        "`ground-station run`, on every change; also its queryable",
        "the agents (query at start, then subscribe), `ground-station monitor`, the recorder",
    ),
    (
        "fleet/{fleet_id}/ground/cmd",
        "Command",
        "`ground-station start`, `stop`, `estop`, `clear`",
        "`ground-station run` (into the fleet status), the agents, the recorder",
    ),
    (
        "fleet/{fleet_id}/sim/truth/{robot_id}",
        "SimTruth",
        "`robot-agent` with a simulated motor controller (`loopback://`, `sim-pty://`), every tick",
        "`fleet sim-clock` (simulated motion capture), the recorder",
    ),
    (
        "fleet/{fleet_id}/sim/clock",
        "SimClock",
        "`fleet sim-clock`",
        "agents with `--sim-time`, `ground-station run --sim-time`, the recorder",
    ),
    (
        "fleet/{fleet_id}/alive/robot/{robot_id}",
        "liveliness token",
        "`robot-agent`, once connected",
        "`fleet sim-clock` (whom to wait for)",
    ),
    (
        "fleet/{fleet_id}/alive/ground",
        "liveliness token",
        "`ground-station run`",
        "`fleet sim-clock` (whom to wait for)",
    ),
)

# The fields every message has, which carry no comment in the source.
_COMMON = {
    "schema_version": "the message schema's version",
    "session_id": "drawn once when the sending process starts",
}

# Unit by the name's suffix, longest first.
_UNITS = (
    ("_m_s2", "m/s²"),
    ("_rad_s", "rad/s"),
    ("_m_s", "m/s"),
    ("_hz", "Hz"),
    ("_rad", "rad"),
    ("_us", "µs"),
    ("_m", "m"),
    ("_s", "s"),
)


def unit_of(name: str) -> str:
    """The unit a field's name says by its suffix (`v_m_s` → m/s), or "" for none."""
    for suffix, unit in _UNITS:
        if name.endswith(suffix):
            return unit
    return ""


# --- descriptions from the source ------------------------------------------------------------
def field_comments(model: type[BaseModel]) -> dict[str, str]:
    """Each field's comment in the class body: on the field's own line, or on the lines just
    above it. A comment above a field also covers the fields right below it that have none
    of their own, up to a blank line."""
    source = textwrap.dedent(inspect.getsource(model))
    comments: dict[int, str] = {}
    full_line: set[int] = set()
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            line = token.start[0]
            comments[line] = token.string.lstrip("#").strip()
            if not token.line[: token.start[1]].strip():
                full_line.add(line)
    body = ast.parse(source).body[0]
    assert isinstance(body, ast.ClassDef)
    found: dict[str, str] = {}
    carried: str | None = None  # a comment above a field, for the fields right below it
    previous_end = -1
    for node in body.body:
        end = node.end_lineno or node.lineno
        is_field = (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and node.target.id in model.model_fields
        )
        if not is_field:
            carried, previous_end = None, end
            continue
        assert isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
        own = [comments[n] for n in range(node.lineno, end + 1) if n in comments]
        above: list[str] = []
        line = node.lineno - 1
        while line in full_line:
            above.insert(0, comments[line])
            line -= 1
        if above:
            carried = " ".join(above)
        elif previous_end != node.lineno - 1:
            carried = None
        if own:
            parts = [" ".join(above)] if above else []
            parts += own
            carried = None
        else:
            parts = [carried] if carried else []
        if parts:
            found[node.target.id] = "; ".join(parts)
        previous_end = end
    return found


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The pydantic models an annotation mentions (in unions, lists, Annotated …)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    found: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        for model in _models_in(arg):
            if model not in found:
                found.append(model)
    return found


def _nested_models(model: type[BaseModel]) -> dict[str, type[BaseModel]]:
    """Every model reachable from `model`'s fields, by name (the JSON Schema's $defs)."""
    found: dict[str, type[BaseModel]] = {}
    pending = [model]
    while pending:
        current = pending.pop(0)
        for field in current.model_fields.values():
            for nested in _models_in(field.annotation):
                if nested.__name__ not in found and nested is not model:
                    found[nested.__name__] = nested
                    pending.append(nested)
    return found


# --- types from the JSON Schema --------------------------------------------------------------
def _number(value: Any) -> str:
    """1.0 → 1, 1000000.0 → 1e6, -1e11 → -1e11, 0.5 → 0.5."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e5:
        return str(int(value))
    if isinstance(value, float):
        mantissa, _, exponent = f"{value:g}".partition("e")
        return mantissa + (f"e{int(exponent)}" if exponent else "")
    return str(value)


def _bounds(schema: dict[str, Any]) -> str:
    """`in 0..1e11`, `≥ 0`, `> 0 and ≤ 1000`, or "" for none."""
    low, high = schema.get("minimum"), schema.get("maximum")
    above, below = schema.get("exclusiveMinimum"), schema.get("exclusiveMaximum")
    if low is not None and high is not None:
        return f"in {_number(low)}..{_number(high)}"
    lower = f"≥ {_number(low)}" if low is not None else None
    if above is not None:
        lower = f"> {_number(above)}"
    upper = f"≤ {_number(high)}" if high is not None else None
    if below is not None:
        upper = f"< {_number(below)}"
    return " and ".join(part for part in (lower, upper) if part)


def _count(schema: dict[str, Any]) -> str:
    low, high = schema.get("minItems"), schema.get("maxItems")
    if low is not None and high is not None:
        return f"{low}..{high} items"
    if low is not None:
        return f"≥ {low} items"
    return "" if high is None else f"≤ {high} items"


def _is_id(schema: dict[str, Any]) -> bool:
    return schema.get("type") == "string" and schema.get("pattern") == f"^{ID_PATTERN}$"


def type_of(schema: dict[str, Any]) -> str:
    """A JSON Schema as a short phrase: `number, 0..1e11`, `array of an id, 1..1000 items`."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{name.lower()})"
    if "anyOf" in schema:
        options = schema["anyOf"]
        real = [o for o in options if o.get("type") != "null"]
        text = " or ".join(type_of(o) for o in real)
        return text + " or null" if len(real) < len(options) else text
    if "oneOf" in schema:
        return "one of " + ", ".join(type_of(o) for o in schema["oneOf"])
    if "const" in schema:
        return f"`{json.dumps(schema['const'])}`"
    if "enum" in schema:
        return "one of " + ", ".join(f"`{json.dumps(v)}`" for v in schema["enum"])
    kind = schema.get("type")
    if kind == "array":
        if "prefixItems" in schema:
            return "[" + ", ".join(type_of(item) for item in schema["prefixItems"]) + "]"
        size = _count(schema)
        items = "ids" if _is_id(schema["items"]) else type_of(schema["items"])
        return f"array of {items}" + (f" ({size})" if size else "")
    if kind == "object" and "patternProperties" in schema:
        ((pattern, value),) = schema["patternProperties"].items()
        what = "id" if pattern == f"^{ID_PATTERN}$" else f"`{pattern}`"
        return f"object: {what} → {type_of(value)}"
    if kind == "string":
        if _is_id(schema):
            return "id"
        if "pattern" in schema:
            return f"string `{schema['pattern']}`"
        if "maxLength" in schema:
            return f"string, ≤ {schema['maxLength']} characters"
        return "string"
    if kind in ("number", "integer"):
        bounds = _bounds(schema)
        return f"{kind} {bounds}" if bounds else str(kind)
    return str(kind)


def _required(name: str, schema: dict[str, Any], required: list[str]) -> str:
    if name in required:
        return "required"
    default = schema.get("default")
    if name == "session_id" and default == PROCESS_SESSION_ID:
        return "optional; default: the receiving process's own session id"
    return f"optional; default `{json.dumps(default, ensure_ascii=False)}`"


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _field_table(model: type[BaseModel], schema: dict[str, Any]) -> list[str]:
    comments = field_comments(model)
    required = schema.get("required", [])
    lines = [
        "| field | type | unit | required / default | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, prop in schema["properties"].items():
        meaning = prop.get("description") or comments.get(name) or _COMMON.get(name, "")
        lines.append(
            f"| `{name}` | {_cell(type_of(prop))} | {unit_of(name)} "
            f"| {_cell(_required(name, prop, required))} | {_cell(meaning)} |"
        )
    return lines


# --- the document ----------------------------------------------------------------------------
def _intro() -> list[str]:
    reserved = ", ".join(f"`{word}`" for word in sorted(RESERVED_IDS))
    kib = defaults.MESSAGE_MAX_BYTES // 1024
    return [
        "# Fleet messages over Zenoh",
        "",
        "<!-- Generated by fleet/messages_doc.py from the models in fleet/messages.py: do not",
        f"edit by hand. Rewrite it with `{REGENERATE}`. -->",
        "",
        "Robot agents, the ground station and the simulation tools talk through one Zenoh",
        "router. Every message is one pydantic model in `fleet/messages.py`; this page is",
        "generated from those models, and a test checks that it is current.",
        "",
        "## Encoding and validation",
        "",
        "- **JSON.** A message is its model's JSON (`fleet.messages.encode`), put with the Zenoh",
        f"  encoding `{ENCODING_PREFIX};<Name>`, for example `{ENCODING_PREFIX};RobotState`. A",
        "  receiver whose payload names another message in its encoding rejects it (`schema`).",
        f"- **`schema_version`** is in every message and is `{SCHEMA_VERSION}`; a message with any",
        "  other value is rejected (`invalid`).",
        "- **`session_id`** is in every message: 16 lower-case hex digits drawn once when the",
        "  sending process starts, so a receiver can tell a restarted sender from a replay (an",
        "  agent ignores a command whose `seq` is not newer than the last one it applied from",
        "  the same session, except an e-stop).",
        '- **Strict validation.** Numbers must be JSON numbers (`"1.0"` is refused; an integer',
        "  field refuses `1.0`), NaN and ±infinity are refused, every magnitude is bounded (the",
        "  ranges in the tables below).",
        "- **Unknown fields are ignored** at the top level of a message, so a newer sender can",
        "  add fields. The parts of a Mission that come from a scenario file (`formation`,",
        "  `control`, `target`, `obstacles`) refuse unknown fields, as scenario files do.",
        f"- **Size cap.** A payload above {defaults.MESSAGE_MAX_BYTES} bytes ({kib} KiB,",
        "  `fleet.defaults.MESSAGE_MAX_BYTES`) is dropped before it is parsed (`oversize`).",
        "- **Ids.** Fleet and robot ids match `" + ID_PATTERN + "`; " + reserved + " are",
        "  reserved and refused as robot ids.",
        "",
        "A malformed message never reaches the receiving code and never raises into Zenoh: it",
        "is dropped and counted by kind in the receiver's `FleetBus.rejected`. The kinds:",
        "",
        "| kind | why |",
        "| --- | --- |",
        f"| `oversize` | more than {defaults.MESSAGE_MAX_BYTES} bytes |",
        "| `schema` | the encoding names another message |",
        "| `json` | not JSON |",
        "| `invalid` | JSON, but a field is missing, of the wrong type or out of range |",
        "| `key_mismatch` | a message with a `robot_id` whose id differs from the robot id in "
        "its key |",
        "| `replay` | a `seq` not newer than one already accepted from the same `session_id` on "
        "the same key |",
        f"| `stale` | a `stamp_s` more than the stamp window (default {defaults.STAMP_WINDOW_S:g} "
        "s) from the receiver's clock |",
        "",
        "**Replays and stale stamps** (`fleet/freshness.py`). Each sender draws its",
        "`session_id` at start and counts `seq` up per key; a receiver remembers the newest",
        "seq per key and session, so a restarted sender (a new session id) is accepted from",
        "any seq, and a recorded message played back is not. In real time a receiver also",
        "drops a message stamped more than `stamp_window_s` from its own clock (robots:",
        "`[timeouts] stamp_window_s`; the ground station: `--stamp-window-s`), which is why",
        "the fleet's clocks are synchronised (docs/deploy.md); in lockstep every stamp is",
        "simulated time and only the order is checked. An e-stop is never dropped for its",
        "seq or its stamp. Query replies (the mission and status an agent asks for) are",
        "answers to this receiver's own question and are not checked.",
        "",
        "An agent also counts a pose fix its EKF refuses (`pose_fix`). Each agent publishes",
        "its total in `RobotState.rejected`; `ground-station monitor` shows it per robot, and",
        "its own count under the table.",
        "",
    ]


def _keys_section() -> list[str]:
    lines = [
        "## Keys",
        "",
        "Every key is spelled in `fleet/keys.py` (`FleetKeys`); `{fleet_id}` and `{robot_id}`",
        "are ids as above.",
        "",
        "| key | message | published by | received by |",
        "| --- | --- | --- | --- |",
    ]
    names = {model.__name__ for model in MESSAGE_TYPES}
    for key, what, publishers, receivers in KEY_TABLE:
        shown = f"[{what}](#{what.lower()})" if what in names else what
        lines.append(f"| `{key}` | {shown} | {_cell(publishers)} | {_cell(receivers)} |")
    listed = {key for key, *_ in KEY_TABLE}
    missing = [m.__name__ for m in MESSAGE_TYPES if m.key_template not in listed]
    if missing:
        raise ValueError(f"KEY_TABLE in fleet/messages_doc.py lacks the key of {missing}")
    lines += [
        "",
        "Subscribers use the wildcard `*` for one robot id, e.g. `fleet/{fleet_id}/robot/*/state`.",
        "",
        "**Liveliness tokens.** An agent declares `alive/robot/{robot_id}` once it is",
        "connected, the ground station `alive/ground`; a token goes when its process ends or",
        "its Zenoh session is lost. The lockstep clock (`fleet sim-clock`) waits for",
        "the tick reports of every participant whose token is present.",
        "",
        "**Queryables** (answered by `ground-station run`):",
        "",
        "- `ground/mission` answers the current Mission (no reply without one);",
        "- `ground/status` answers the current FleetStatus;",
        "- `ground/mission_push` takes a Mission as the query's payload, publishes it on",
        "  `ground/mission` and answers it back, or answers an error text for a payload that",
        "  is missing or not a valid Mission.",
        "",
        "An agent that starts (or restarts) after the ground station asks `ground/mission`",
        "and `ground/status`, so it starts in the fleet's state, an e-stop included.",
        "",
        "**The recorder** (`ground-station record`, `ground-station run --record`) subscribes",
        "to every data key above, none of the liveliness tokens, and writes each valid message",
        "to MCAP with its JSON Schema.",
        "",
        "## `fleet schema`",
        "",
        "`uv run fleet schema` prints one JSON object with every message's key template and",
        "JSON Schema (`fleet.messages.schema_catalogue()`):",
        "",
        "```json",
        '{"RobotState": {"key": "fleet/{fleet_id}/robot/{robot_id}/state", "schema": {...}}, ...}',
        "```",
        "",
        "The schema's `session_id` default is the printing process's own session id, so it",
        "differs from run to run.",
        "",
    ]
    return lines


def _message_section(model: type[FleetMessage]) -> list[str]:
    schema = model.model_json_schema()
    lines = [
        f"### {model.__name__}",
        "",
        schema.get("description", "").strip(),
        "",
        f"Key `{model.key_template}`, encoding `{model.encoding()}`.",
        "",
    ]
    lines += _field_table(model, schema)
    nested = _nested_models(model)
    for name, definition in schema.get("$defs", {}).items():
        lines += ["", f"#### {name}", ""]
        description = definition.get("description")
        if description:
            lines += [_cell(description), ""]
        lines.append(f"Part of [{model.__name__}](#{model.__name__.lower()}).")
        if definition.get("additionalProperties") is False:
            lines[-1] += " Unknown fields are refused."
        lines.append("")
        lines += _field_table(nested[name], definition)
    if "StaticTarget" in schema.get("$defs", {}):
        lines += [
            "",
            "A target is a StaticTarget, a SegmentsTarget or a SinusoidTarget, as its `motion`",
            'says; without `motion` it is `"static"`.',
        ]
    return lines


def render_messages_doc() -> str:
    """The whole of docs/messages.md."""
    lines = _intro() + _keys_section()
    lines += ["## Messages", ""]
    lines += [
        "One section per message, in the order of `fleet.messages.MESSAGE_TYPES`. The unit is",
        "what the field's name says by its suffix (`_m`, `_s`, `_rad`, `_m_s`, `_rad_s`,",
        "`_hz`); the meaning is the comment next to the field in the code, where there is one.",
        "A field marked optional may be left out and then takes its default; `null` is a value",
        "only where the type says so.",
    ]
    for model in MESSAGE_TYPES:
        lines.append("")
        lines += _message_section(model)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(render_messages_doc(), end="")
