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


def replace_file(path: Path, data: bytes, mode: int = 0o600) -> None:
    """Write a file that no one but its owner can read at any moment (a key, a secret;
    `mode` 0644 for what is public, a certificate): into a new file of mode `mode` in the
    same folder (O_EXCL and O_NOFOLLOW: never a file or a link that was there), renamed
    over `path` once whole and synced. An existing file, whatever its mode, is replaced,
    never rewritten: its old inode never holds the new contents, and a link at `path` is
    replaced, not followed."""
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    try:
        with os.fdopen(fd, "wb") as out:
            os.fchmod(out.fileno(), mode)  # whatever the umask took away
            out.write(data)
            out.flush()
            os.fsync(out.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()
        raise
    folder = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(folder)  # the rename itself, through a power cut
    finally:
        os.close(folder)
