"""The hardware watchdog of the real AVR binary: a firmware that hangs (the harness
switches off every interrupt source it sleeps on) no longer feeds it, the MCU resets and
boots again, and a host that keeps commanding sees the restart through the boot counter,
re-handshakes and goes on."""

from __future__ import annotations

import contextlib
import time

from firmware_toolchain import built
from waiting import eventually

from firmware_bridge import firmware_process as fp
from firmware_bridge.link import LinkDownError, SerialLink

HANG_AT_S = 1.5


def test_a_hung_firmware_is_reset_by_its_watchdog_and_the_host_sees_the_restart(tmp_path):
    built("avr")
    process = fp.FirmwareProcess(
        "avr", fp.RobotOptions(), tmp_path / "truth.jsonl",
        extra=("--hang-at-s", repr(HANG_AT_S), "--eeprom", str(tmp_path / "eeprom.bin")),
    )  # fmt: skip
    link = SerialLink(process.device_path, stats_interval_s=0.2)
    try:
        link.open()
        assert eventually(lambda: link.mcu_stats is not None, 5.0)
        first_boot = link.mcu_stats.boot_count
        end = time.monotonic() + HANG_AT_S + 3.0
        while time.monotonic() < end and link.stats().mcu_restarts == 0:
            with contextlib.suppress(LinkDownError):  # reconnecting after the reset
                link.stop()  # a parked robot's host: STOP every tick, no FAULT to see
            time.sleep(0.02)
        assert link.stats().mcu_restarts == 1
        assert eventually(lambda: link.mcu_stats is not None
                          and link.mcu_stats.boot_count == first_boot + 1, 5.0)  # fmt: skip
        assert eventually(lambda: link.state.value == "connected", 5.0)
    finally:
        link.close()
        said = process.stop()
    assert "firmware hung" in said and "avr reset (watchdog)" in said, said
    assert "crashed" not in said
