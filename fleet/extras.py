"""Optional dependencies (the `pyproject.toml` extras): whether one is installed, and the
error that says which extra to install when a command needs it."""

from __future__ import annotations

import importlib

from fleet.errors import FleetError

# what each extra provides, by the module a command imports
EXTRAS = {"foxglove": ("view", "foxglove-sdk")}


def installed(module: str) -> bool:
    """Whether `module` imports: found is not enough, a package whose native library will
    not load is found and then fails to import."""
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def require(module: str, needed_for: str) -> None:
    """FleetError naming the extra, unless `module` can be imported."""
    if installed(module):
        return
    extra, package = EXTRAS[module]
    raise FleetError(
        f"{needed_for} needs the `{extra}` extra ({package} is not installed): "
        f"uv sync --extra {extra}, or pip install 'zenoh-fleet[{extra}]'"
    )
