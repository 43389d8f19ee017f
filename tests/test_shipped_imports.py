"""Every module that ships imports without the dev-only dependencies (filterpy, hypothesis).

What ships is the wheel's package list in pyproject.toml, robot_agent and firmware_bridge
always among them. Each module is imported in a fresh interpreter in which a
`sys.meta_path` finder refuses those two, as on a robot installed from the wheel; the
same set-up without the (unshipped) `benchmarks` package checks the `fleet` command.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEV_ONLY = ("filterpy", "hypothesis")

# Run first in each fresh interpreter: the named packages then import as if not installed.
_REFUSE = """
import importlib, importlib.abc, json, sys, traceback

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        top = name.partition(".")[0]
        if top in {refused!r}:
            raise ModuleNotFoundError(f"{{top}} is not installed here", name=top)
        return None

sys.meta_path.insert(0, Refuse())
"""
_IMPORT_EACH = """
failed = {{}}
for name in {modules!r}:
    try:
        importlib.import_module(name)
    except BaseException:
        failed[name] = traceback.format_exc(limit=-3)
print(json.dumps(failed))
"""


def shipped_packages() -> list[str]:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    wheel = pyproject.get("tool", {}).get("hatch", {}).get("build", {}).get("targets", {})
    listed = wheel.get("wheel", {}).get("packages", [])
    return sorted({"robot_agent", "firmware_bridge", *listed})


def modules_of(package: str) -> list[str]:
    names = []
    for path in sorted((ROOT / package).rglob("*.py")):
        if path.name == "__main__.py":
            continue  # importing it would run it
        parts = path.relative_to(ROOT).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def import_without_dev_only(modules: list[str]) -> dict[str, str]:
    """Import each module in a fresh interpreter with filterpy and hypothesis refused;
    the ones that failed, with the end of their traceback."""
    done = run_without(DEV_ONLY, _IMPORT_EACH.format(modules=modules))
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def run_without(refused: tuple[str, ...], code: str) -> subprocess.CompletedProcess[str]:
    """Run `code` with `python -c` in a fresh interpreter where `refused` cannot import."""
    return subprocess.run(
        [sys.executable, "-c", _REFUSE.format(refused=set(refused)) + code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_every_shipped_module_imports_without_the_dev_only_dependencies():
    modules = [m for package in shipped_packages() for m in modules_of(package)]
    assert "robot_agent.estimator" in modules and "firmware_bridge.link" in modules
    failed = import_without_dev_only(modules)
    assert failed == {}, "\n".join(f"{name}:\n{tb}" for name, tb in failed.items())


def test_the_dev_only_dependencies_really_are_refused():
    # The negative control: benchmark code that needs filterpy fails in the same set-up.
    failed = import_without_dev_only(["benchmarks.ekf_filterpy", "hypothesis.strategies"])
    assert "filterpy is not installed here" in failed["benchmarks.ekf_filterpy"]
    assert "hypothesis is not installed here" in failed["hypothesis.strategies"]


def test_fleet_without_the_benchmarks_package_says_what_is_missing():
    # Installed from the wheel, there is no `benchmarks`: `fleet` still works, and
    # `fleet bench ekf` says why it cannot run.
    done = run_without(
        ("benchmarks", *DEV_ONLY),
        "from fleet.cli import main\n"
        "assert main(['bench', 'serial', '--json', '--frames', '100', '--repeat', '1']) == 0\n"
        "sys.exit(main(['bench', 'ekf']))\n",
    )
    assert done.returncode == 2, done.stderr
    assert "the EKF benchmark is not installed" in done.stderr


def test_a_robot_needs_neither_the_view_nor_the_certificate_tools():
    """A robot installs no extras: everything but the ground station's view imports without
    foxglove-sdk and cryptography, and asking for the view says which extra it needs."""
    modules = [
        m for package in ("fleet", "robot_agent", "firmware_bridge", "ground_station")
        for m in modules_of(package) if not m.startswith("ground_station.view")
    ]  # fmt: skip
    refused = ("foxglove", "cryptography", *DEV_ONLY)
    failed = json.loads(
        run_without(refused, _IMPORT_EACH.format(modules=modules)).stdout.splitlines()[-1]
    )
    assert "robot_agent.cli" in modules and "ground_station.cli" in modules
    assert failed == {}, "\n".join(f"{name}:\n{tb}" for name, tb in failed.items())
    done = run_without(refused, "from ground_station.cli import main\nsys.exit(main(['view']))\n")
    assert done.returncode == 2, done.stderr
    assert "the view needs the `view` extra" in done.stderr
    negative = run_without(refused, "import ground_station.view\n")
    assert "foxglove is not installed here" in negative.stderr


def test_a_robot_installs_neither_plots_nor_recordings():
    """matplotlib and mcap are the simulator's and the ground station's extras: with them
    refused (and the view's and the certificates' tools), every module of the agent and
    the motor-controller bridge imports, `robot-agent --help` answers, and what needs
    them says which extra to install."""
    modules = [m for package in ("robot_agent", "firmware_bridge") for m in modules_of(package)]
    refused = ("matplotlib", "mcap", "foxglove", "cryptography", *DEV_ONLY)
    failed = json.loads(
        run_without(refused, _IMPORT_EACH.format(modules=modules)).stdout.splitlines()[-1]
    )
    assert "robot_agent.agent" in modules and failed == {}, failed
    helped = run_without(refused, "from robot_agent.cli import main\nsys.exit(main(['--help']))\n")
    assert helped.returncode == 0 and "usage: robot-agent" in helped.stdout, helped.stderr
    for module, words in (("fleet.sim.plots", "plotting needs the `sim` or `ground` extra"),
                          ("fleet.recording", "recording needs the `sim` or `ground` extra")):  # fmt: skip
        done = run_without(refused, f"import {module}\n")
        assert words in done.stderr, done.stderr
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    required = " ".join(pyproject["project"]["dependencies"])
    assert "matplotlib" not in required and "mcap" not in required
