"""The robot's side of the serial protocol, each implementation on a real pty: the Python
model (`PtyFirmwareServer`), the hosted C build and the AVR binary in simavr. The C ones
are built once per run (firmware_toolchain: without the toolchain they are skipped with
the reason, unless CI=true, where a missing toolchain fails)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from firmware_toolchain import built
from raw_host import RawHost

from firmware_bridge import firmware_process as fp

IMPLS = ("python", "hosted", "avr")


class Device:
    """One implementation's robot side: its pty, and how to boot it again."""

    def __init__(self, impl: str, folder: Path) -> None:
        self.impl = impl
        self.folder = folder
        self._process: fp.FirmwareProcess | None = None
        self._server = None
        self.boots = 0
        self.boot()

    def boot(self, motor_reversed: tuple[str, ...] = (),
             encoder_reversed: tuple[str, ...] = ()) -> None:  # fmt: skip
        """(Re)start it: a new boot, with its boot counter one higher; the robot around it
        wired with these motors and encoders ("L", "R") backwards."""
        self.close()
        self.boots += 1
        if self.impl == "python":
            from firmware_bridge.sim_firmware.config import firmware_config_from_options
            from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer

            options = {"boot_count": str(self.boots)}
            if motor_reversed:
                options["motor_reversed"] = "".join(motor_reversed)
            if encoder_reversed:
                options["encoder_reversed"] = "".join(encoder_reversed)
            self._server = PtyFirmwareServer(firmware_config_from_options(options))
            self._server.start()
            self.path = self._server.device_path
            return
        # the non-volatile memory that keeps the boot counter, kept across boots
        if self.impl == "hosted":
            extra = ("--boot-count-file", str(self.folder / "boot_count"))
        else:
            extra = ("--eeprom", str(self.folder / "eeprom.bin"))
        robot = fp.RobotOptions(motor_reversed=motor_reversed, encoder_reversed=encoder_reversed)
        self._process = fp.FirmwareProcess(
            self.impl, robot, self.folder / f"truth-{self.boots}.jsonl", extra=extra
        )
        self.path = self._process.device_path

    def close(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None
        if self._process is not None:
            said = self._process.stop()
            self._process = None
            assert "runtime error" not in said and "AddressSanitizer" not in said, said


@pytest.fixture
def host(device) -> Iterator[RawHost]:
    """A raw-frame host on the device's pty."""
    raw = RawHost(device.path)
    yield raw
    raw.close()


@pytest.fixture(params=IMPLS)
def device(request, tmp_path) -> Iterator[Device]:
    impl = request.param
    if impl != "python":
        built(impl)
    dev = Device(impl, tmp_path)
    try:
        yield dev
    finally:
        dev.close()
