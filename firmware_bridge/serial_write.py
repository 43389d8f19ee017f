"""Writing a frame to a serial port within a deadline, timing out only when bytes are left.

pyserial's POSIX `write()` with a `write_timeout` raises `SerialTimeoutException` whenever
the timeout has expired by the time its `os.write()` returns, even when that write took
every byte (pyserial issue 281, open). A host whose process is descheduled for longer
than the timeout (a loaded Raspberry Pi, a fleet of agents on a few cores) then reports a
frame as lost that the device received, and a HELLO "timed out" fails the handshake.
`write_within` writes to the port's non-blocking descriptor itself and times out only if
the device still has not taken every byte at the deadline. Ports that are not a POSIX
device (a `socket://` URL, a test double) keep their own `write()`.
"""

from __future__ import annotations

import fcntl
import os
import select
import time
from typing import Any

import serial


def _nonblocking_fd(port: Any) -> int | None:
    """The descriptor of a pyserial POSIX port opened non-blocking (as pyserial opens every
    device), else None."""
    posix = getattr(serial, "serialposix", None)
    if posix is None or not isinstance(port, posix.Serial) or port.fd is None:
        return None
    if not fcntl.fcntl(port.fd, fcntl.F_GETFL) & os.O_NONBLOCK:
        return None
    return port.fd


def write_within(port: Any, data: bytes, timeout_s: float) -> None:
    """Write all of `data` to `port`, or raise `serial.SerialTimeoutException` if some of it
    is still unwritten `timeout_s` after the call (then part of it may have been written),
    or `serial.SerialException` if the device fails."""
    fd = _nonblocking_fd(port)
    if fd is None:
        port.write(data)
        return
    deadline_s = time.monotonic() + timeout_s
    left = memoryview(data)
    while left:
        try:
            left = left[os.write(fd, left) :]
            continue
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as err:
            raise serial.SerialException(f"write failed: {err}") from err
        wait_s = deadline_s - time.monotonic()
        if wait_s <= 0:
            raise serial.SerialTimeoutException(
                f"write timeout: {len(left)} of {len(data)} bytes not taken"
            )
        select.select([], [fd], [], wait_s)
