"""Pydantic's validation errors in words: the field, what was given, what is expected.

Pydantic names a union's members by their internal types in an error's location
(`initial_pose.tuple[constrained-float, constrained-float, float].1`, then again as
`initial_pose.literal['first_pose_fix']`); a user needs one line for the field saying
what it got and what it takes. No I/O.
"""

from __future__ import annotations

import re
from typing import Any

from pydantic import ValidationError

# a location part that is a type, not a field: how pydantic tags a union's members
_TYPE_PART = re.compile(r"^[a-z][a-z-]*\[.*\]$|^(?:constrained-)?(?:float|int|str|bool|none)$")
_TAGGED_UNIONS = {"target": ("static", "segments", "sinusoid")}  # tags that are not types
_NUMBER = re.compile(r"^(?:constrained-)?(?:float|int)$")


def _type_in_words(tag: str) -> str:
    """`tuple[constrained-float, constrained-float, float]` → `a list of 3 numbers`."""
    if tag.startswith("literal["):
        return " or ".join(f'"{v}"' for v in re.findall(r"'([^']*)'", tag))
    if tag.startswith(("tuple[", "list[")):
        inner = [p.strip() for p in tag[tag.index("[") + 1 : -1].split(",")]
        if tag.startswith("tuple[") and all(_NUMBER.match(p) for p in inner):
            return f"a list of {len(inner)} numbers"
        return "a list"
    if _NUMBER.match(tag):
        return "a number"
    return {"str": "text", "bool": "true or false", "none": "nothing"}.get(
        tag.removeprefix("constrained-"), "another kind of value"
    )


def _message(problem: dict[str, Any]) -> str:
    kind, message = problem["type"], problem["msg"].removeprefix("Value error, ")
    if kind == "missing":
        return "missing (required field)"
    if kind == "extra_forbidden":
        return "unknown field"
    words = message.replace("Input should be a valid number", "expected a number")
    words = words.replace("Input should be a valid integer", "expected a whole number")
    words = words.replace("Input should be a valid string", "expected text")
    words = words.replace("Input should be a valid list", "expected a list")
    words = words.replace("Input should be a valid tuple", "expected a list")
    words = words.replace("Input should be a valid dictionary", "expected a table")
    words = words.replace("Input should be a finite number", "expected a finite number")
    words = words.replace("Input should be ", "must be ")
    if kind != "value_error":  # a validator's own words name the value already
        words += f", got {_given(problem['input'])}"
    return words


def _given(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _split(loc: tuple[int | str, ...]) -> tuple[str, str | None, str]:
    """(the field's dotted path, the union member's type tag or None, the path inside it)."""
    parts = [str(p) for p in loc]
    for index, part in enumerate(parts):
        tags = _TAGGED_UNIONS.get(parts[index - 1], ()) if index else ()
        if _TYPE_PART.match(part) or part in tags:
            return ".".join(parts[:index]), part, ".".join(parts[index + 1 :])
    return ".".join(parts), None, ""


def describe_validation_error(err: ValidationError) -> str:
    """One line per bad field: its dotted path, what was given, what it takes."""
    lines: list[str] = []
    unions: dict[str, list[tuple[str, str, dict[str, Any]]]] = {}
    place: dict[str, int] = {}  # a union field's line
    for problem in err.errors(include_url=False):
        field, tag, inner = _split(problem["loc"])
        if field == "target" and problem["type"] == "union_tag_invalid":
            given = problem["input"].get("motion") if isinstance(problem["input"], dict) else None
            lines.append("  target.motion: must be one of 'static', 'segments', 'sinusoid', "
                         f"got {_given(given)}")  # fmt: skip
        elif tag is None or tag in _TAGGED_UNIONS.get(field.rsplit(".", 1)[-1], ()):
            where = ".".join(p for p in (field, inner) if p) or "(top level)"
            lines.append(f"  {where}: {_message(problem)}")
        else:
            if field not in unions:
                place[field] = len(lines)
                lines.append("")  # filled in below, once every member's error is in
            unions.setdefault(field, []).append((tag, inner, problem))
    for field, members in unions.items():
        whole = [p["input"] for _tag, inner, p in members if not inner]
        given = f"got {_given(whole[0])}: " if whole else ""
        expected = []
        for tag in dict.fromkeys(tag for tag, _inner, _p in members):
            words = _type_in_words(tag)
            details = [
                f"item {int(inner.split('.')[0]) + 1}: {_message(p)}"
                if inner.split(".")[0].isdigit() else f"{inner}: {_message(p)}"
                for t, inner, p in members if t == tag and inner
            ]  # fmt: skip
            expected.append(f"{words} ({'; '.join(details)})" if details else words)
        lines[place[field]] = f"  {field}: {given}expected {' or '.join(expected)}"
    return "\n".join(lines)
