"""The C firmware's own unit tests (firmware/tests, `make test`: the portable core on the
fake hardware layer, under the address and undefined-behaviour sanitizers), run from here
so that the README's test command runs them too."""

from __future__ import annotations

import subprocess

from firmware_toolchain import require_toolchain

from firmware_bridge import firmware_process as fp


def test_the_cores_unit_tests_pass_under_the_sanitizers():
    require_toolchain()
    fp.build(str(fp.BUILD_DIR / "hosted" / "test_core"))
    done = subprocess.run([str(fp.BUILD_DIR / "hosted" / "test_core")], capture_output=True,
                          text=True, timeout=120, check=False)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    checks, _, failed = done.stdout.strip().splitlines()[-1].partition(" checks, ")
    assert int(checks) >= 60 and failed == "0 failed", done.stdout
