"""Output folders and files of the commands that write them: created, or one clear
error; private files (keys, secrets) readable by their owner alone from the start."""

from __future__ import annotations

import contextlib
import os
import secrets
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


def write_private_file(path: Path, data: bytes) -> None:
    """Write a private file (a key, a secret) that no one else can read at any moment:
    into a new file of mode 0600 in the same folder (O_EXCL and O_NOFOLLOW: never a file
    or a link that was there), renamed over `path` once whole. An existing file,
    whatever its mode, is replaced, never rewritten: its old inode never holds the new
    contents."""
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    try:
        with os.fdopen(fd, "wb") as out:
            os.fchmod(out.fileno(), 0o600)  # whatever the umask took away
            out.write(data)
            out.flush()
            os.fsync(out.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()
        raise
