"""Serve the simulated firmware on a TCP port, for hosts on another machine (`socket://`).

One host at a time; when it disconnects the server waits for the next. While nobody is
connected the model keeps running and its telemetry is dropped, as a UART's would be.
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable

from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.server import FirmwareServer
from fleet import defaults


class TcpFirmwareServer(FirmwareServer):
    """A simulated MCU listening on `host:port` (port 0 picks a free one)."""

    def __init__(
        self,
        config: FirmwareConfig | None = None,
        seed: int = defaults.SIM_SEED,
        host: str = "127.0.0.1",
        port: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(config, seed, clock)
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
            self._listener.listen(1)
        except OSError:
            self._listener.close()
            raise
        self._listener.setblocking(False)
        self.host, self.port = self._listener.getsockname()[:2]
        self._conn: socket.socket | None = None

    @property
    def address(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def _wait_fd(self) -> int:
        return (self._conn or self._listener).fileno()

    def _read(self) -> bytes | None:
        if self._conn is None:
            with contextlib.suppress(OSError):  # nobody waiting, or gave up already
                conn, _ = self._listener.accept()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._conn = conn
                with self.lock:
                    self._new_host()
            return None
        try:
            data = self._conn.recv(4096)
        except BlockingIOError:
            return None
        except OSError:
            data = b""
        if not data:  # the host went away; wait for the next one
            self._drop_connection()
            return None
        return data

    def _write(self, frame: bytes) -> int:
        if self._conn is None:
            return 0
        try:
            return self._conn.send(frame)
        except BlockingIOError:
            return 0
        except OSError:
            self._drop_connection()
            return 0

    def _drop_connection(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None

    def _close_transport(self) -> None:
        self._drop_connection()
        self._listener.close()
