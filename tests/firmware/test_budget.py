"""The AVR build's budget on the ATmega328P: at most 75 % of its 32 KiB of flash and 60 %
of its 2 KiB of RAM, the stack's high-water mark included (measured by the harness from
the 0xC5 the firmware paints over its free RAM at start-up), while the firmware is kept
busy on every path that goes deep: replies, refusals, telemetry at the link's maximum."""

from __future__ import annotations

import time

from firmware_toolchain import FLASH_BYTES, RAM_BYTES, avr_sections, built
from raw_host import RawHost, raw_frame

from firmware_bridge import firmware_process as fp
from firmware_bridge.messages import Configure, GetStats, Ping, SetWheelSpeeds, Stats


def test_flash_and_ram_with_the_stack_stay_within_the_budget(tmp_path):
    built("avr")
    sections = avr_sections(fp.AVR_ELF)
    flash = sections[".text"] + sections.get(".data", 0)
    static_ram = sections.get(".data", 0) + sections.get(".bss", 0) + sections.get(".noinit", 0)
    process = fp.FirmwareProcess("avr", fp.RobotOptions(), tmp_path / "truth.jsonl",
                                 extra=("--report-stack",))  # fmt: skip
    try:
        host = RawHost(process.device_path)
        host.handshake()
        host.send(Configure(200, 196))
        end = time.monotonic() + 2.0
        k = 0
        while time.monotonic() < end:
            host.send(SetWheelSpeeds(3.0 if k % 2 else -3.0, 2.0))
            host.send(Ping(k))
            if k % 10 == 0:
                host.send(GetStats())
                host.send_bytes(raw_frame(0x02, host.seq, b"\xff\xff\xff\x7f" * 2))  # NaN
                host.send_bytes(raw_frame(0x82, host.seq, bytes(38)))  # the wrong way
            k += 1
            host.pump(0.02)
        assert host.of(Stats)  # it was answering all along
        host.close()
    finally:
        said = process.stop()
    figures = dict(line.split() for line in process.last_words.splitlines() if line.strip())
    stack = int(figures["stack_high_water_bytes"])
    assert int(figures["ram_static_bytes"]) == static_ram, (figures, sections)
    assert 50 < stack < RAM_BYTES - static_ram, figures  # measured, and the paint was found
    assert flash <= 0.75 * FLASH_BYTES, flash
    assert static_ram + stack <= 0.60 * RAM_BYTES, (static_ram, stack)
    assert "crashed" not in said and "reset" not in said, said
