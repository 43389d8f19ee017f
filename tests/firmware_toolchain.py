"""The C firmware's toolchain and builds, for every test that runs the C firmware: built
once per test run (`make -C firmware`, incremental); without the toolchain such a test is
skipped with the reason, unless CI=true, where a missing toolchain fails it."""

from __future__ import annotations

import os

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
