"""Output folders of the commands that write files: created, or one clear error."""

from __future__ import annotations

from pathlib import Path

from fleet.errors import FleetError


def output_folder(path: Path, what: str = "output folder") -> Path:
    """`path` as a folder, created with its parents if need be; FleetError if it cannot
    be (a file is there, no permission, a read-only or pseudo file system)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FleetError(f"cannot create {what} {path}: {err.strerror or err}") from None
    return path


def output_file(path: Path, what: str) -> Path:
    """`path` if a file can be written there later (its folder exists, it is not a
    folder); FleetError naming `what` if not: found out before the run, not at its end."""
    if path.is_dir() or not path.parent.is_dir():
        raise FleetError(f"{what} {path} is a folder or in no folder that exists")
    return path
