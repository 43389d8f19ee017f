"""The operator secret: what the live view's `clear`, `start` and `stop` services ask of
a viewer before they act.

TLS proves the view to the viewer, not the viewer to the view, and the view's services
publish with the ground station's rights: without a secret, anyone who reaches the view's
port could release an e-stop or start the fleet. `estop` asks for nothing (stopping is
always safe). The secret is made by `ground-station certs init` (`DIR/operator.secret`)
or, where there is none, when a view first starts; its file is readable by its owner
alone, and a viewer sends it in the request's `secret` field.
"""

from __future__ import annotations

import hmac
import os
import re
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from fleet.errors import FleetError
from fleet.output import output_folder, replace_file

SECRET_FILE = "operator.secret"
# what the layout in docs/foxglove/ sends until the operator pastes the secret in
PLACEHOLDER = "PASTE-THE-OPERATOR-SECRET"
_SECRET = re.compile(r"^[A-Za-z0-9_-]{16,200}$")


@dataclass(frozen=True)
class OperatorSecret:
    value: str
    path: Path  # where it is kept: named when a viewer's request lacks it

    def admits(self, given: object) -> bool:
        """`given` is the secret; compared in constant time."""
        return isinstance(given, str) and hmac.compare_digest(
            given.encode("utf-8", "surrogatepass"), self.value.encode()
        )


def default_path(certs: Path | None) -> Path:
    """The fleet's certificate folder's, or this user's own (XDG state folder)."""
    if certs is not None:
        return certs / SECRET_FILE
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "zenoh-fleet" / SECRET_FILE


def make_secret(path: Path) -> OperatorSecret:
    """A new secret, written to `path` (0600, replacing what was there)."""
    output_folder(path.parent, "folder of the operator secret")
    value = secrets.token_urlsafe(24)
    replace_file(path, f"{value}\n".encode())
    return OperatorSecret(value, path)


def load_secret(path: Path) -> OperatorSecret:
    """The secret kept in `path`; FleetError if it cannot be read, is not one, or others
    may read it."""
    try:
        mode = stat.S_IMODE(path.stat().st_mode)
        text = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as err:
        why = getattr(err, "strerror", None) or err
        raise FleetError(f"cannot read the operator secret {path}: {why}") from None
    if mode & 0o077:
        raise FleetError(
            f"the operator secret {path} is readable by others (mode {mode:04o}): chmod 600 {path}"
        )
    if not _SECRET.match(text):
        raise FleetError(
            f"{path} holds no operator secret (16 to 200 of A-Z a-z 0-9 _ -): remove it "
            "and one is made at the next start"
        )
    return OperatorSecret(text, path)


def load_or_make(path: Path) -> tuple[OperatorSecret, bool]:
    """The secret in `path`, or a new one written there; and whether it is new."""
    if path.exists():
        return load_secret(path), False
    return make_secret(path), True
