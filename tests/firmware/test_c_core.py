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


def test_the_c_cores_protocol_constants_are_the_python_ones():
    """firmware/core/proto.h spells the protocol again, in C: every type byte, payload
    length, flag, fault code, range and limit there is the one firmware_bridge has."""
    import re

    from firmware_bridge import messages as m
    from fleet import defaults

    header = (fp.FIRMWARE_DIR / "core" / "proto.h").read_text()
    c = {name: int(value, 0) for name, value in
         re.findall(r"\b([A-Z][A-Z0-9_]+)\s*=?\s*(0x[0-9A-Fa-f]+|\d+)u?\b", header)}  # fmt: skip
    for message_id in m.MessageId:
        assert c[f"MSG_{message_id.name}"] == message_id, message_id
        cls = m.BY_TYPE_ID[message_id]
        assert c[f"LEN_{message_id.name}"] == cls.STRUCT.size, message_id
    assert c["LEN_STATS_V2"] == m.StatsV2.STRUCT.size
    for prefix, flags in (("STATUS", m.StatusFlag), ("FAULT", m.FaultCode),
                          ("WIRING", m.WiringFlag)):  # fmt: skip
        for flag in flags:
            assert c[f"{prefix}_{flag.name}"] == flag, flag
    assert c["WIRING_ALL"] == m.WIRING_FLAGS_ALL
    assert (c["WATCHDOG_MS_MIN"], c["WATCHDOG_MS_MAX"]) == m.WATCHDOG_MS_RANGE
    assert (c["TELEMETRY_HZ_MIN"], c["TELEMETRY_HZ_MAX"]) == m.TELEMETRY_HZ_RANGE
    assert (c["FAULT_REPLY_BURST"], c["FAULT_REPLIES_PER_S"]) == (
        m.FAULT_REPLY_BURST, m.FAULT_REPLIES_PER_S)  # fmt: skip
    assert c["TELEMETRY_LINK_SHARE_NUM"] / c["TELEMETRY_LINK_SHARE_DEN"] == (
        m.TELEMETRY_LINK_SHARE_MAX)  # fmt: skip
    assert c["PROTO_VERSION"] == defaults.SERIAL_PROTOCOL_VERSION
