"""`fleet bench firmware --json`, a short run of all three implementations: every figure is
there for each, of its type and within its range, null where it has no meaning (with the
reason in the notes). Nothing here judges a speed: the figures are what the bench is for.

Needs the C firmware's toolchain (the hosted build, the AVR build and the simavr harness):
without it the test is skipped with the reason, unless CI=true, where it fails."""

from __future__ import annotations

import json
import math

from firmware_toolchain import FLASH_BYTES, RAM_BYTES, avr_sections, built, require_toolchain

from firmware_bridge import firmware_process as fp
from firmware_bridge.firmware_bench import IMPLS, KEYS
from fleet.cli import main


def _number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def test_a_short_run_reports_every_figure_for_every_implementation(capsys):
    require_toolchain()
    built("hosted")
    built("avr")
    argv = ["bench", "firmware", "--json", "--seconds", "1", "--commands", "20", "--no-build"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    rows = {row["impl"]: row for row in report["implementations"]}
    assert list(rows) == list(IMPLS)
    for impl, row in rows.items():
        assert set(row) == set(KEYS), impl
        p50, p99 = row["cmd_to_pwm_p50_us"], row["cmd_to_pwm_p99_us"]
        assert _number(p50) and _number(p99) and p99 >= p50 >= 0, (impl, p50, p99)
        assert _number(row["watchdog_err_ms"]) and row["watchdog_err_ms"] >= 0, impl
        assert _number(row["telemetry_jitter_p99_us"]), impl
        assert row["telemetry_jitter_p99_us"] >= 0, impl
        assert _number(row["sim_realtime_factor"]) and row["sim_realtime_factor"] > 0, impl
        notes = report["notes"][impl]
        assert notes["cmd_to_pwm"] and notes["watchdog"] and notes["jitter"], impl

    for impl in ("python", "hosted"):  # no MCU of their own: null, and the table says why
        row = rows[impl]
        for key in ("mcu_idle_fraction", "flash_bytes", "ram_bytes", "flash_percent",
                    "ram_percent"):  # fmt: skip
            assert row[key] is None, (impl, key)
        assert "null" in report["notes"][impl]["mcu_idle_fraction"]
        assert "null" in report["notes"][impl]["flash_ram"]
        assert row["sim_realtime_factor"] == 1.0

    avr = rows["avr"]
    idle = avr["mcu_idle_fraction"]
    assert set(idle) == {"50hz", "max_hz"}
    assert _number(idle["50hz"]) and _number(idle["max_hz"])
    assert 0 < idle["max_hz"] <= idle["50hz"] <= 1, idle  # more telemetry, more work
    sections = avr_sections(fp.AVR_ELF)
    flash = sections[".text"] + sections[".data"]
    static = sections[".data"] + sections[".bss"] + sections.get(".noinit", 0)
    assert avr["flash_bytes"] == flash
    assert avr["flash_percent"] == round(100 * flash / FLASH_BYTES, 2)
    assert isinstance(avr["ram_bytes"], int) and avr["ram_bytes"] > static  # and a stack
    assert avr["ram_percent"] == round(100 * avr["ram_bytes"] / RAM_BYTES, 2) < 100
