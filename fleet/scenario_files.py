"""Reading scenarios: TOML files by path, and the built-in scenarios by name."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from fleet.errors import FleetError
from fleet.scenario import Scenario, parse_scenario

BUILTIN_PACKAGE = "fleet.scenarios"


def builtin_names() -> list[str]:
    """The built-in scenarios' names, sorted."""
    return sorted(
        entry.name.removesuffix(".toml")
        for entry in resources.files(BUILTIN_PACKAGE).iterdir()
        if entry.name.endswith(".toml")
    )


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        if str(name_or_path) not in builtin_names():
            raise FleetError(
                f"no scenario {str(name_or_path)!r}: not a file, and not a built-in "
                f"({', '.join(builtin_names())})"
            )
        text = resources.files(BUILTIN_PACKAGE).joinpath(f"{name_or_path}.toml").read_text()
        return parse_scenario(text, f"built-in scenario {name_or_path}", str(name_or_path))
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise FleetError(f"{path}: cannot read scenario file: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise FleetError(f"{path}: not a text file (expected TOML)") from None
    return parse_scenario(text, str(path), path.stem)
