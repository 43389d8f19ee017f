"""The generated sections of docs/messages.md: the message limits, and a section per
message rendered from the models in `fleet.messages`. The prose around them lives in the
document itself.

Field names, types, ranges, defaults and required fields come from each model's JSON
Schema (what `fleet schema` prints); a field's meaning from the schema's description
where it has one, else from the comment next to the field in the model's source. The test
suite compares the sections with their rendering, so they cannot drift from the code.
Rewrite them after a change with `uv run python -m fleet.messages_doc`.
"""

from __future__ import annotations

import ast
import inspect
import io
import json
import sys
import textwrap
import tokenize
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from fleet import defaults
from fleet.doc_sections import generated_section, replace_section
from fleet.keys import ID_PATTERN, RESERVED_IDS
from fleet.messages import (
    ENCODING_PREFIX,
    MESSAGE_TYPES,
    PROCESS_SESSION_ID,
    SCHEMA_VERSION,
    FleetMessage,
)

REGENERATE = "uv run python -m fleet.messages_doc"
DOC_PATH = Path(__file__).resolve().parents[1] / "docs" / "messages.md"
LIMITS = ("<!-- BEGIN GENERATED: limits (fleet/messages_doc.py) -->",
          "<!-- END GENERATED: limits -->")  # fmt: skip
MESSAGES = ("<!-- BEGIN GENERATED: messages (fleet/messages_doc.py) -->",
            "<!-- END GENERATED: messages -->")  # fmt: skip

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


# --- the sections ---------------------------------------------------------------------------
def render_limits() -> str:
    """What every message shares, with the values the code holds."""
    reserved = ", ".join(f"`{word}`" for word in sorted(RESERVED_IDS))
    size = defaults.MESSAGE_MAX_BYTES
    rows = [
        ("encoding", f"`{ENCODING_PREFIX};<Name>`"),
        ("schema version", f"`{SCHEMA_VERSION}`"),
        ("size cap", f"{size} bytes ({size // 1024} KiB)"),
        ("id pattern (fleet and robot ids)", f"`{ID_PATTERN}`"),
        ("reserved (refused as robot ids)", reserved),
        ("stamp window, default", f"{defaults.STAMP_WINDOW_S:g} s"),
    ]
    lines = ["| limit | value |", "| --- | --- |"]
    lines += [f"| {name} | {_cell(value)} |" for name, value in rows]
    return "\n".join(lines) + "\n"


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


def render_messages() -> str:
    """A section per message, in the order of `fleet.messages.MESSAGE_TYPES`."""
    lines: list[str] = []
    for model in MESSAGE_TYPES:
        if lines:
            lines.append("")
        lines += _message_section(model)
    return "\n".join(lines) + "\n"


SECTIONS = ((LIMITS, render_limits), (MESSAGES, render_messages))


def stale_sections(document: str) -> list[str]:
    """The generated sections of `document` that differ from their rendering (by marker)."""
    return [begin for (begin, end), render in SECTIONS
            if generated_section(document, begin, end) != render()]  # fmt: skip


def rewrite(path: Path = DOC_PATH) -> None:
    for (begin, end), render in SECTIONS:
        replace_section(path, begin, end, render())


if __name__ == "__main__":
    rewrite(Path(sys.argv[1]) if len(sys.argv) > 1 else DOC_PATH)
