"""Runs a `FirmwareModel` in real time behind a byte transport (a pty or a TCP socket).

The model's MCU clock follows the wall clock; telemetry goes out when due, received bytes
are decoded and handled as they arrive. Subclasses provide the transport: which fd to
wait on, how to read and how to write. Run `serve` in the calling thread (the CLI does)
or `start()` a thread; `stop()` ends serving and closes the transport, which the host
sees as the device disappearing.
"""

from __future__ import annotations

import select
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from types import TracebackType

from firmware_bridge.codec import encode
from firmware_bridge.messages import Message
from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.line_noise import LineNoise
from firmware_bridge.sim_firmware.model import FirmwareModel, ReceivedMessage
from fleet import defaults


class FirmwareServer(ABC):
    """A simulated MCU behind some transport. Accessors read the model under `lock`."""

    def __init__(
        self,
        config: FirmwareConfig | None = None,
        seed: int = defaults.SIM_SEED,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or FirmwareConfig()
        self.model = FirmwareModel(self.config, seed)
        self.noise = LineNoise(self.config.frame_fault_rate, seed)
        self.lock = threading.Lock()
        self.tx_dropped_bytes = 0
        self._clock = clock
        self._seq = 0
        # A delimiter before the first frame to each host (protocol §2): the host then
        # drops whatever partial frame it holds instead of our first one.
        self._delimit_next = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    # --- transport, provided by subclasses ------------------------------------------------
    @property
    @abstractmethod
    def address(self) -> str:
        """What a host passes to `SerialLink` (a device path or a pyserial URL)."""
        ...

    @abstractmethod
    def _wait_fd(self) -> int:
        """The file descriptor to wait on for input."""
        ...

    @abstractmethod
    def _read(self) -> bytes | None:
        """Bytes from the host; None when there is nothing (or nobody) to read from."""
        ...

    @abstractmethod
    def _write(self, frame: bytes) -> int:
        """Write a frame without blocking; return how many bytes went out."""
        ...

    @abstractmethod
    def _close_transport(self) -> None: ...

    # --- lifecycle ------------------------------------------------------------------------
    def start(self) -> str:
        """Serve in a background thread; return the address the host should open."""
        self._thread = threading.Thread(target=self.serve, name="sim-firmware", daemon=True)
        self._thread.start()
        return self.address

    def stop(self) -> None:
        """Stop serving and close the transport (the host sees the device vanish)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.close()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._close_transport()

    def __enter__(self) -> FirmwareServer:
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

    def true_pose_at(self, mcu_time_us: int) -> tuple[float, float, float] | None:
        """The true pose when the telemetry frame stamped `mcu_time_us` was sampled."""
        with self.lock:
            return self.model.truth_at_telemetry.get(mcu_time_us)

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
                fd = self._wait_fd()
                readable, _, _ = select.select([fd], [], [], min(max(wait_s, 0.0), 0.02))
            except (OSError, ValueError):
                return
            if not readable:
                continue
            data = self._read()
            if not data:
                continue
            with self.lock:
                data = self.noise.apply(data)  # what the line did to it on the way in
                self._send(self.model.advance_to(now_us()))  # telemetry due before the input
                self._send(self.model.receive(data))

    def _new_host(self) -> None:
        """A transport calls this when another host may be listening from now on."""
        self._delimit_next = True
        self.model.decoder.discard_partial()  # the last host's unfinished frame is not this one's

    def _send(self, messages: Sequence[Message]) -> None:
        for message in messages:
            frame = encode(message, self._seq)
            if self._delimit_next:
                frame = b"\x00" + frame
            self._seq = (self._seq + 1) & 0xFF
            frame = self.noise.apply(frame)  # and on the way out
            written = self._write(frame) if frame else 0
            if frame and written == len(frame):  # a frame the line lost delimits nothing
                self._delimit_next = False
            self.tx_dropped_bytes += len(frame) - written
