"""Which of the project's packages may import which, read from the source with `ast`.

- `fleet`, the shared core, imports none of the others;
- `firmware_bridge` imports only `fleet`;
- `robot_agent` imports `fleet` and `firmware_bridge`;
- `ground_station` imports only `fleet`;
- `benchmarks` (benchmark-only code, not shipped) may import any of them, and nothing
  shipped imports it.

Command-line entry points (every `cli.py`, `fleet/bench_cli.py` and `fleet/sim_cli.py`) wire packages
together and may import anything. Every import counts: at module level, inside functions,
under `if TYPE_CHECKING:`, and `importlib.import_module("...")` with a literal name.
Third-party and standard-library imports are not restricted here.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

ALLOWED: dict[str, frozenset[str]] = {
    "fleet": frozenset({"fleet"}),
    "firmware_bridge": frozenset({"fleet", "firmware_bridge"}),
    "robot_agent": frozenset({"fleet", "firmware_bridge", "robot_agent"}),
    "ground_station": frozenset({"fleet", "ground_station"}),
    "benchmarks": frozenset(
        {"fleet", "firmware_bridge", "robot_agent", "ground_station", "benchmarks"}
    ),
}
FIRST_PARTY = frozenset(ALLOWED)
ENTRY_POINTS = frozenset({Path("fleet/bench_cli.py"), Path("fleet/sim_cli.py")})


def is_entry_point(relative: Path) -> bool:
    return relative.name == "cli.py" or relative in ENTRY_POINTS


@dataclass(frozen=True)
class Import:
    module: str  # the importing module, e.g. "fleet.sim.run"
    path: Path  # its file, relative to the root
    line: int
    target: str  # the imported module, absolute

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.module} imports {self.target}"


def module_name(relative: Path) -> str:
    parts = relative.with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def _literal_import(call: ast.Call) -> str | None:
    """The module name of `importlib.import_module("x")` or `__import__("x")`, else None."""
    func = call.func
    callee = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
    if callee not in {"import_module", "__import__"} or not call.args:
        return None
    first = call.args[0]
    return first.value if isinstance(first, ast.Constant) and isinstance(first.value, str) else None


def imports_of(path: Path, root: Path) -> list[Import]:
    """Every import in one file, wherever it is (functions, TYPE_CHECKING blocks)."""
    relative = path.relative_to(root)
    module = module_name(relative)
    is_package = path.name == "__init__.py"
    found: list[Import] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            # The rules are per top-level package, which `from X import y` shares with X.
            targets = [_resolve(node, module, is_package)]
        elif isinstance(node, ast.Call) and (name := _literal_import(node)) is not None:
            targets = [name]
        found += [Import(module, relative, node.lineno, t) for t in targets if t]
    return found


def violations(root: Path) -> list[str]:
    """Every import that breaks the rules, as 'path:line: module imports target (why)'."""
    out: list[str] = []
    for package in sorted(ALLOWED):
        if not (root / package).is_dir():
            continue  # a package not written yet has nothing to break
        for path in sorted((root / package).rglob("*.py")):
            relative = path.relative_to(root)
            if is_entry_point(relative):
                continue
            for imp in imports_of(path, root):
                top = imp.target.partition(".")[0]
                if top in FIRST_PARTY and top not in ALLOWED[package]:
                    allowed = ", ".join(sorted(ALLOWED[package]))
                    out.append(f"{imp} ({package} may import only {allowed})")
    return sorted(set(out))


def test_packages_import_only_the_layers_below_them():
    found = violations(ROOT)
    assert found == [], "layering broken:\n" + "\n".join(found)


def test_every_package_at_the_root_has_a_rule():
    packages = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    assert packages - FIRST_PARTY == set(), "add the new package to ALLOWED in this test"
    assert {"fleet", "firmware_bridge", "robot_agent"} <= packages


def _write(root: Path, relative: str, source: str) -> None:
    path = root / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(source, encoding="utf-8")


def test_a_violation_names_the_module_and_the_import(tmp_path):
    _write(tmp_path, "fleet/__init__.py", "")
    _write(tmp_path, "fleet/core.py", "import math\nfrom fleet import defaults\n")
    _write(
        tmp_path,
        "fleet/sneaky.py",
        "def f():\n    from robot_agent.ekf import PlanarEkf\n    return PlanarEkf\n",
    )
    _write(tmp_path, "fleet/bench_cli.py", "from robot_agent import anything\n")  # entry point
    _write(tmp_path, "firmware_bridge/__init__.py", "")
    _write(tmp_path, "firmware_bridge/cli.py", "import ground_station\n")  # entry point
    _write(
        tmp_path,
        "firmware_bridge/sub/__init__.py",
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import robot_agent.odometry\n",
    )
    _write(tmp_path, "firmware_bridge/sub/thing.py", "from .. import link\nfrom ... import x\n")
    _write(
        tmp_path,
        "ground_station/station.py",
        "import importlib\nimportlib.import_module('firmware_bridge.link')\n",
    )
    assert violations(tmp_path) == [
        "firmware_bridge/sub/__init__.py:3: firmware_bridge.sub imports robot_agent.odometry "
        "(firmware_bridge may import only firmware_bridge, fleet)",
        "fleet/sneaky.py:2: fleet.sneaky imports robot_agent.ekf (fleet may import only fleet)",
        "ground_station/station.py:2: ground_station.station imports firmware_bridge.link "
        "(ground_station may import only fleet, ground_station)",
    ]


def test_relative_imports_resolve_against_the_importing_package(tmp_path):
    _write(tmp_path, "robot_agent/sub/__init__.py", "from . import a\nfrom ..b import c\n")
    _write(tmp_path, "robot_agent/sub/mod.py", "from . import a\nfrom ..b import c\n")
    targets = {
        (imp.module, imp.target)
        for name in ("sub/__init__.py", "sub/mod.py")
        for imp in imports_of(tmp_path / "robot_agent" / name, tmp_path)
    }
    assert targets == {
        ("robot_agent.sub", "robot_agent.sub"),
        ("robot_agent.sub", "robot_agent.b"),
        ("robot_agent.sub.mod", "robot_agent.sub"),
        ("robot_agent.sub.mod", "robot_agent.b"),
    }
