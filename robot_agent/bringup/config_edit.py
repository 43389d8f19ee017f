"""Corrections written into the robot config in place, its comments and layout kept.

The bring-up tools (the wiring check, the calibration) end with values for `[wiring]`,
`[wheels]` or `[imu]`. `update_robot_config` sets them with tomlkit, which keeps every
comment, the order and the layout of the rest (a comment on a changed line too), checks
that the new text is still a valid robot configuration, and only then replaces the file:
a new file in the same folder with the old one's permissions, renamed over it. A link is
followed: the file it points to is the one replaced.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Mapping
from pathlib import Path

import tomlkit
from tomlkit.exceptions import TOMLKitError
from tomlkit.items import InlineTable, Table

from fleet.errors import FleetError
from fleet.output import replace_file
from robot_agent.config import parse_robot_config

_NOT_SET = "(not set)"


def _render(value: object) -> str:
    """A value as TOML writes it (a float as its repr: the shortest that reads back)."""
    return tomlkit.item(value).as_string()


def _plain(value: object) -> object:
    """A float subclass (numpy's) as a plain float, so it is written as one."""
    return float(value) if isinstance(value, float) else value


def _read(path: Path) -> tuple[str, tomlkit.TOMLDocument]:
    try:
        data = path.read_bytes()
    except OSError as err:
        raise FleetError(f"cannot read robot configuration {path}: {err.strerror or err}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise FleetError(f"robot configuration {path} is not UTF-8 text: {err}") from None
    try:
        return text, tomlkit.parse(text)
    except TOMLKitError as err:
        raise FleetError(f"{path}: not valid TOML: {err}") from None
    except RecursionError:
        raise FleetError(f"{path}: not valid TOML: nested too deeply") from None


def _table(document: tomlkit.TOMLDocument, name: str, path: Path) -> Table | InlineTable:
    """The document's table `name`, added at its end if it has none."""
    if name not in document:
        document.add(name, tomlkit.table())
    table = document[name]
    if not isinstance(table, Table | InlineTable):
        raise FleetError(f"{path}: {name} is not a table, cannot set values in it")
    return table


def _same_line_endings(old_text: str, new_text: str) -> str:
    """New lines end as the file's did: tomlkit ends the lines it adds with \\n alone."""
    if "\r\n" in old_text and old_text.count("\r\n") == old_text.count("\n"):
        return new_text.replace("\r\n", "\n").replace("\n", "\r\n")
    return new_text


def update_robot_config(path: Path, updates: Mapping[str, Mapping[str, object]]) -> str:
    """Set each table's keys in the robot config at `path` (tables created at its end),
    validate the result and replace the file with it; the changes, one line each
    ("wheels.wheel_separation_m: 0.16 → 0.1648"), or "no changes" (the file untouched).

    FleetError, the file untouched, if it cannot be read, is not UTF-8 TOML, or would
    no longer be a valid robot configuration."""
    text, document = _read(path)
    changes = []
    for name, values in updates.items():
        table = _table(document, name, path)
        for key, value in values.items():
            value = _plain(value)
            old = table.get(key)
            if old is not None:
                old = old.unwrap() if hasattr(old, "unwrap") else old
                if type(old) is type(value) and old == value:
                    continue
            table[key] = value
            before = _NOT_SET if old is None else _render(old)
            changes.append(f"{name}.{key}: {before} → {_render(value)}")
    if not changes:
        return "no changes"
    new_text = _same_line_endings(text, tomlkit.dumps(document))
    parse_robot_config(new_text, str(path))  # FleetError naming the file and the fields
    target = Path(os.path.realpath(path))
    try:
        mode = stat.S_IMODE(target.stat().st_mode)
        replace_file(target, new_text.encode("utf-8"), mode)
    except OSError as err:
        raise FleetError(
            f"cannot write robot configuration {path}: {err.strerror or err}"
        ) from None
    return "\n".join(changes)
