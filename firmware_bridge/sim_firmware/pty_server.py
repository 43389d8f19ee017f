"""Serve the simulated firmware on a real pseudo-terminal pair (os.openpty).

The host opens the slave side (`device_path`, or the stable symlink `link_path`, as udev's
/dev/serial/by-id names do) with pyserial, exactly as it would open a USB-serial adapter.
Closing the server closes the pty, which the host sees as the device being unplugged.
"""

from __future__ import annotations

import contextlib
import os
import time
import tty
from collections.abc import Callable

from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.server import FirmwareServer
from fleet import defaults


def make_link(link_path: str, device_path: str) -> None:
    """A stable symlink `link_path` → `device_path`, made atomically (as udev's
    /dev/serial/by-id names are). A stale link of an earlier run is replaced; anything
    else at that path is someone's: FileExistsError."""
    if os.path.lexists(link_path) and not os.path.islink(link_path):
        raise FileExistsError(f"{link_path} exists and is not a symlink: not replaced")
    tmp = f"{link_path}.{os.getpid()}.tmp"
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    os.symlink(device_path, tmp)
    os.replace(tmp, link_path)


def remove_link(link_path: str, device_path: str) -> None:
    """Remove `link_path` if it still points at `device_path` (not a newer run's)."""
    with contextlib.suppress(OSError):
        if os.readlink(link_path) == device_path:
            os.unlink(link_path)


class PtyFirmwareServer(FirmwareServer):
    """A simulated MCU on a pty."""

    def __init__(
        self,
        config: FirmwareConfig | None = None,
        seed: int = defaults.SIM_SEED,
        link_path: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(config, seed, clock)
        self.link_path = link_path
        self._master_fd, self._slave_fd = os.openpty()
        # Raw: no echo, no line editing, a byte pipe like a UART. The server keeps the slave
        # open too, so the pty survives hosts that close and reopen it.
        tty.setraw(self._slave_fd)
        os.set_blocking(self._master_fd, False)
        self.device_path = os.ttyname(self._slave_fd)
        if link_path is not None:
            try:
                make_link(link_path, self.device_path)
            except OSError:
                self.link_path = None
                self.close()
                raise

    @property
    def address(self) -> str:
        return self.link_path or self.device_path

    def _wait_fd(self) -> int:
        return self._master_fd

    def _read(self) -> bytes | None:
        try:
            return os.read(self._master_fd, 4096)
        except BlockingIOError:
            return None
        except OSError:
            time.sleep(0.01)  # no reader on the slave side right now
            return None

    def _write(self, frame: bytes) -> int:
        try:
            return os.write(self._master_fd, frame)
        except BlockingIOError:
            return 0  # nobody reading: bytes are lost, as on a real UART
        except OSError:
            return 0

    def _close_transport(self) -> None:
        for fd in (self._master_fd, self._slave_fd):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.link_path is not None:
            remove_link(self.link_path, self.device_path)
