"""Optional dependencies (the `pyproject.toml` extras): whether one is installed, and the
error that says which extra to install when a command needs it."""

from __future__ import annotations

import importlib

from fleet.errors import FleetError

# which extras provide the module a command imports (the first is named in errors)
EXTRAS = {
    "foxglove": (("view",), "foxglove-sdk"),
    # the simulator's and the ground station's: a robot neither plots nor records
    "matplotlib": (("sim", "ground"), "matplotlib"),
    "mcap": (("sim", "ground"), "mcap"),
}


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
    extras, package = EXTRAS[module]
    named = " or ".join(f"`{extra}`" for extra in extras)
    raise FleetError(
        f"{needed_for} needs the {named} extra ({package} is not installed): "
        f"uv sync --extra {extras[0]}, or pip install 'zenoh-fleet[{extras[0]}]'"
    )
