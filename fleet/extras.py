"""Optional dependencies (the `pyproject.toml` extras): whether one is installed, and the
error that says which extra to install when a command needs it."""

from __future__ import annotations

import importlib.util

from fleet.errors import FleetError

# what each extra provides, by the module a command imports
EXTRAS = {"foxglove": ("view", "foxglove-sdk")}


def installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ImportError:  # a finder that refuses it outright
        return False


def require(module: str, needed_for: str) -> None:
    """FleetError naming the extra, unless `module` can be imported."""
    if installed(module):
        return
    extra, package = EXTRAS[module]
    raise FleetError(
        f"{needed_for} needs the `{extra}` extra ({package} is not installed): "
        f"uv sync --extra {extra}, or pip install 'zenoh-fleet[{extra}]'"
    )
