"""The C firmware's toolchain and builds, for every test that runs the C firmware: built
once per test run (`make -C firmware`, incremental); without the toolchain such a test is
skipped with the reason, unless CI=true, where a missing toolchain fails it."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from firmware_bridge import firmware_process as fp

_built: dict[str, str | None] = {}
_TARGETS = {"hosted": ("hosted",), "avr": ("avr", "sim")}


def require_toolchain() -> None:
    why = fp.toolchain_missing()
    if why is None:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI needs the firmware toolchain: {why}")
    pytest.skip(f"the C firmware needs its toolchain: {why}")


def built(impl: str) -> None:
    """Build what `impl` (hosted, avr) runs on, once per test run; fail with make's output."""
    require_toolchain()
    if impl not in _built:
        try:
            fp.build(*_TARGETS[impl])
            _built[impl] = None
        except Exception as err:  # the build's own output says why
            _built[impl] = str(err)
    if _built[impl] is not None:
        pytest.fail(_built[impl])


FLASH_BYTES, RAM_BYTES = 32768, 2048  # the ATmega328P's


def avr_sections(elf: Path) -> dict[str, int]:
    """Each section's size in bytes, as `avr-size -A` gives them (read here on its own,
    so that the tests do not check the firmware's figures with the code that made them)."""
    out = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes
