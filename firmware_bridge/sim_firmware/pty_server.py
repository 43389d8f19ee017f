"""Serve a `FirmwareModel` over a real pseudo-terminal pair, in real time.

The host opens the slave side (`device_path`, or the stable symlink `link_path`, as udev's
/dev/serial/by-id names do) with pyserial, exactly as it would open a USB-serial adapter.
Run `serve` in the calling thread (the CLI does) or `start()` a thread; `stop()` closes
the pty, which the host sees as the device disappearing.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Sequence
from types import TracebackType

from firmware_bridge.codec import StreamDecoder, encode
from firmware_bridge.messages import Hello, Message
from firmware_bridge.sim_firmware.model import FirmwareConfig, FirmwareModel, ReceivedMessage


class PtyFirmwareServer:
    """A simulated MCU on a pty. Thread-safe accessors read the model under `lock`."""

    def __init__(
        self,
        config: FirmwareConfig | None = None,
        seed: int = 0,
        link_path: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or FirmwareConfig()
        self.model = FirmwareModel(self.config, seed)
        self.decoder = StreamDecoder(self.config.protocol_version)
        self.link_path = link_path
        self.lock = threading.Lock()
        self.tx_dropped_bytes = 0
        self._clock = clock
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd)  # no echo, no line editing: a byte pipe like a UART
        os.set_blocking(self._master_fd, False)
        self.device_path = os.ttyname(self._slave_fd)
        if link_path is not None:
            tmp = f"{link_path}.{os.getpid()}.tmp"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(self.device_path, tmp)
            os.replace(tmp, link_path)
        self._closed = False

    # --- lifecycle ------------------------------------------------------------------------
    def start(self) -> str:
        """Serve in a background thread; return the device path the host should open."""
        self._thread = threading.Thread(target=self.serve, name="sim-firmware", daemon=True)
        self._thread.start()
        return self.link_path or self.device_path

    def stop(self) -> None:
        """Stop serving and close the pty (the host sees the device vanish)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for fd in (self._master_fd, self._slave_fd):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.link_path is not None:
            with contextlib.suppress(OSError):
                if os.readlink(self.link_path) == self.device_path:
                    os.unlink(self.link_path)

    def __enter__(self) -> PtyFirmwareServer:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # --- what tests and the simulator may look at ------------------------------------------
    def received(self) -> list[ReceivedMessage]:
        with self.lock:
            return list(self.model.received)

    def true_pose(self) -> tuple[float, float, float]:
        with self.lock:
            p = self.model.pose
            return (p.x_m, p.y_m, p.theta_rad)

    def set_motor_fault(self, faulted: bool) -> None:
        with self.lock:
            self._send(self.model.set_motor_fault(faulted))

    # --- the loop -------------------------------------------------------------------------
    def serve(self, stop: threading.Event | None = None) -> None:
        """Run until `stop` (or `self.stop()`) is set."""
        stop_event = stop or self._stop
        start_s = self._clock()
        start_us = self.model.time_us

        def now_us() -> int:
            return start_us + int((self._clock() - start_s) * 1e6)

        while not stop_event.is_set() and not self._stop.is_set():
            with self.lock:
                self._send(self.model.advance_to(now_us()))
                wait_s = (self.model.next_telemetry_us - now_us()) * 1e-6
            try:
                readable, _, _ = select.select([self._master_fd], [], [], min(max(wait_s, 0), 0.02))
            except (OSError, ValueError):
                return
            if not readable:
                continue
            try:
                data = os.read(self._master_fd, 4096)
            except BlockingIOError:
                continue
            except OSError:
                time.sleep(0.01)  # no reader on the slave side right now
                continue
            with self.lock:
                self.model.advance_to(now_us())
                rejected_before = self.decoder.stats.rejected_total
                for decoded in self.decoder.feed(data):
                    self._send(self.model.handle(decoded))
                if self.decoder.stats.rejected_total != rejected_before:
                    self.model.note_rx_error()
                mismatch = self.decoder.last_version_mismatch
                if isinstance(mismatch, Hello):
                    # Answer anyway, so the host can say which version this firmware speaks.
                    self.decoder.last_version_mismatch = None
                    self._send([self.model.hello_reply()])

    def _send(self, messages: Sequence[Message]) -> None:
        for message in messages:
            frame = encode(message, self._seq)
            self._seq = (self._seq + 1) & 0xFF
            try:
                written = os.write(self._master_fd, frame)
            except BlockingIOError:
                written = 0  # nobody reading: bytes are lost, as on a real UART
            except OSError:
                return
            self.tx_dropped_bytes += len(frame) - written
