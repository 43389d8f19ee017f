"""The host side of the serial link: pyserial device, reader thread, handshake, reconnects.

`SerialLink(url).open()` opens any pyserial URL (/dev/ttyUSB0, /dev/pts/N, socket://…),
handshakes (protocol version, firmware identity, limits) and starts a reader thread that
keeps the latest telemetry and link statistics. When the device disappears the link
reports it at once (state DISCONNECTED, `on_state_change`), then keeps reopening the same
URL with exponential backoff and re-handshakes when it is back.
"""

from __future__ import annotations

import collections
import contextlib
import enum
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import serial

from firmware_bridge.codec import REJECTION_KINDS, Decoded, StreamDecoder, encode
from firmware_bridge.messages import (
    Configure,
    Fault,
    Hello,
    HelloReply,
    Message,
    Ping,
    Pong,
    SetWheelSpeeds,
    Stop,
    Telemetry,
)
from fleet import defaults
from fleet.errors import FleetError

_log = logging.getLogger(__name__)


class LinkState(enum.Enum):
    CONNECTING = "connecting"
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    CLOSED = "closed"


class LinkDownError(FleetError):
    """A command was attempted while the device is not connected."""


@dataclass(frozen=True)
class LinkStats:
    """A snapshot of what the link has seen since it was opened."""

    state: LinkState
    frames_rx: int
    frames_tx: int
    bytes_rx: int
    bytes_tx: int
    rx_frames_per_s: float  # over the last second
    tx_frames_per_s: float
    rejected: dict[str, int]
    rx_seq_gaps: int  # frames lost MCU→host, from (seq − expected) mod 256
    disconnects: int
    reconnects: int
    commands_clamped: int
    commands_refused: int
    tx_timeouts: int
    faults: int
    callback_errors: int  # on_telemetry / on_state_change raised (logged)
    command_rtt_last_s: float | None  # command sent → first telemetry that shows it applied
    command_rtt_mean_s: float | None
    last_error: str | None


@dataclass
class _Counters:
    frames_rx: int = 0
    frames_tx: int = 0
    bytes_rx: int = 0
    bytes_tx: int = 0
    rx_seq_gaps: int = 0
    disconnects: int = 0
    reconnects: int = 0
    commands_clamped: int = 0
    commands_refused: int = 0
    tx_timeouts: int = 0
    faults: int = 0
    callback_errors: int = 0
    rtt_last_s: float | None = None
    rtt_sum_s: float = 0.0
    rtt_count: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECTION_KINDS, 0))


SerialFactory = Callable[..., Any]


class SerialLink:
    """One motor controller behind one serial URL."""

    def __init__(
        self,
        url: str,
        baudrate: int = defaults.SERIAL_BAUDRATE,
        handshake_timeout_s: float = defaults.SERIAL_HANDSHAKE_TIMEOUT_S,
        protocol_version: int = defaults.SERIAL_PROTOCOL_VERSION,
        backoff_min_s: float = defaults.SERIAL_REOPEN_BACKOFF_MIN_S,
        backoff_max_s: float = defaults.SERIAL_REOPEN_BACKOFF_MAX_S,
        on_state_change: Callable[[LinkState], None] | None = None,
        on_telemetry: Callable[[Telemetry, float], None] | None = None,
        serial_factory: SerialFactory = serial.serial_for_url,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.url = url
        self.baudrate = baudrate
        self.handshake_timeout_s = handshake_timeout_s
        self.protocol_version = protocol_version
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.on_state_change = on_state_change
        self.on_telemetry = on_telemetry
        self._serial_factory = serial_factory
        self._clock = clock
        self.firmware: HelloReply | None = None
        self.state = LinkState.CLOSED
        self._port: Any = None
        self._decoder = StreamDecoder(protocol_version)
        self._counters = _Counters()
        self._last_error: str | None = None
        self._lock = threading.Lock()  # counters, state, latest telemetry
        self._write_lock = threading.Lock()
        self._state_cv = threading.Condition(self._lock)
        self._telemetry_cv = threading.Condition(self._lock)
        self._latest: tuple[Telemetry, float] | None = None
        self._telemetry_count = 0
        self._faults: collections.deque[Fault] = collections.deque(maxlen=64)
        self._pongs: dict[int, float] = {}
        self._pending_commands: dict[int, float] = {}
        self._rx_times: collections.deque[float] = collections.deque()
        self._tx_times: collections.deque[float] = collections.deque()
        self._tx_seq = 0
        self._rx_expected_seq: int | None = None
        self._configured: Configure | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- lifecycle ------------------------------------------------------------------------
    def open(self) -> HelloReply:
        """Open the device and handshake; raise FleetError with the reason if either fails."""
        if self._thread is not None:
            raise FleetError(f"link to {self.url} is already open")
        self._stop.clear()
        self._set_state(LinkState.CONNECTING)
        try:
            port = self._open_port()
            reply = self._handshake(port)
        except FleetError:
            self._set_state(LinkState.CLOSED)
            raise
        self._thread = threading.Thread(target=self._run, name=f"serial-{self.url}", daemon=True)
        self._thread.start()
        return reply

    def close(self) -> None:
        """Stop the reader thread and close the device. Safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_port()
        self._set_state(LinkState.CLOSED)

    def __enter__(self) -> SerialLink:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- commands -------------------------------------------------------------------------
    def set_wheel_speeds(self, left_rad_s: float, right_rad_s: float) -> int:
        """Send wheel-speed setpoints; return the frame's sequence byte.

        A non-finite speed is refused (FleetError, nothing is sent); a speed beyond the
        firmware's max_wheel_speed_rad_s is clamped to it and counted.
        """
        speeds = (float(left_rad_s), float(right_rad_s))
        if not all(math.isfinite(s) for s in speeds):
            with self._lock:
                self._counters.commands_refused += 1
            raise FleetError(f"refused non-finite wheel speeds {speeds} rad/s; nothing was sent")
        limit = self.firmware.max_wheel_speed_rad_s if self.firmware else math.inf
        clamped = tuple(max(-limit, min(limit, s)) for s in speeds)
        if clamped != speeds:
            with self._lock:
                self._counters.commands_clamped += 1
        return self._send(SetWheelSpeeds(*clamped), command=True)

    def stop(self) -> int:
        """Brake both wheels now."""
        return self._send(Stop(), command=True)

    def configure(self, watchdog_s: float, telemetry_hz: float) -> None:
        """Set watchdog timeout and telemetry rate; re-applied after every reconnect."""
        message = Configure(round(watchdog_s * 1000), round(telemetry_hz))
        if not (10 <= message.watchdog_ms <= 10_000 and 1 <= message.telemetry_hz <= 1000):
            raise FleetError("watchdog_s must be in 0.01..10 and telemetry_hz in 1..1000")
        self._configured = message
        self._send(message)

    def ping(self, timeout_s: float = 1.0) -> float:
        """Round trip of a PING/PONG in seconds; FleetError if no answer in time."""
        token = int(self._clock() * 1e6) & 0xFFFFFFFF
        sent = self._clock()
        self._send(Ping(token))
        deadline = sent + timeout_s
        with self._lock:
            while token not in self._pongs:
                left = deadline - self._clock()
                if left <= 0:
                    raise FleetError(f"{self.url}: no PONG within {timeout_s} s")
                self._telemetry_cv.wait(min(left, 0.05))
            return self._pongs.pop(token) - sent

    # --- what the agent reads -------------------------------------------------------------
    def latest_telemetry(self) -> tuple[Telemetry, float] | None:
        """The newest telemetry and the host clock when it arrived, or None."""
        with self._lock:
            return self._latest

    def wait_telemetry(self, timeout_s: float, after: int | None = None) -> Telemetry | None:
        """Block until telemetry number `after`+1 (default: the next one) has arrived."""
        deadline = self._clock() + timeout_s
        with self._lock:
            target = (self._telemetry_count if after is None else after) + 1
            while self._telemetry_count < target:
                left = deadline - self._clock()
                if left <= 0:
                    return None
                self._telemetry_cv.wait(left)
            return self._latest[0] if self._latest else None

    @property
    def telemetry_count(self) -> int:
        with self._lock:
            return self._telemetry_count

    def faults(self) -> list[Fault]:
        with self._lock:
            return list(self._faults)

    def wait_state(self, state: LinkState, timeout_s: float) -> bool:
        deadline = self._clock() + timeout_s
        with self._lock:
            while self.state is not state:
                left = deadline - self._clock()
                if left <= 0:
                    return False
                self._state_cv.wait(left)
            return True

    def stats(self) -> LinkStats:
        now = self._clock()
        with self._lock:
            c = self._counters
            for times in (self._rx_times, self._tx_times):
                while times and times[0] < now - 1.0:
                    times.popleft()
            return LinkStats(
                state=self.state,
                frames_rx=c.frames_rx,
                frames_tx=c.frames_tx,
                bytes_rx=c.bytes_rx,
                bytes_tx=c.bytes_tx,
                rx_frames_per_s=float(len(self._rx_times)),
                tx_frames_per_s=float(len(self._tx_times)),
                rejected=dict(c.rejected),
                rx_seq_gaps=c.rx_seq_gaps,
                disconnects=c.disconnects,
                reconnects=c.reconnects,
                commands_clamped=c.commands_clamped,
                commands_refused=c.commands_refused,
                tx_timeouts=c.tx_timeouts,
                faults=c.faults,
                callback_errors=c.callback_errors,
                command_rtt_last_s=c.rtt_last_s,
                command_rtt_mean_s=c.rtt_sum_s / c.rtt_count if c.rtt_count else None,
                last_error=self._last_error,
            )

    # --- internals ------------------------------------------------------------------------
    def _set_state(self, state: LinkState) -> None:
        with self._lock:
            if self.state is state:
                return
            self.state = state
            self._state_cv.notify_all()
        if self.on_state_change is not None:
            self._call_back(self.on_state_change, state)

    def _open_port(self) -> Any:
        try:
            port = self._serial_factory(
                self.url, baudrate=self.baudrate, timeout=0.05, write_timeout=0.5
            )
        except (serial.SerialException, OSError, ValueError) as err:
            raise FleetError(f"cannot open serial device {self.url}: {err}") from err
        with self._lock:
            self._port = port
            self._decoder = StreamDecoder(self.protocol_version)
            self._rx_expected_seq = None
        return port

    def _close_port(self) -> None:
        with self._lock:
            port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()

    def _handshake(self, port: Any) -> HelloReply:
        """Send HELLO (repeated every 0.2 s) until HELLO_REPLY; FleetError on timeout/mismatch."""
        try:
            return self._handshake_on(port)
        except FleetError:
            self._close_port()
            raise

    def _handshake_on(self, port: Any) -> HelloReply:
        deadline = self._clock() + self.handshake_timeout_s
        next_hello = 0.0
        while True:
            if self._stop.is_set():
                raise FleetError(f"link to {self.url} was closed during the handshake")
            now = self._clock()
            if now >= deadline:
                self._close_port()
                raise FleetError(
                    f"{self.url}: no handshake reply within {self.handshake_timeout_s} s "
                    f"(is a motor controller speaking this protocol at {self.baudrate} baud?)"
                )
            if now >= next_hello:
                self._write_frame(port, Hello(self.protocol_version))
                next_hello = now + 0.2
            try:
                chunk = port.read(port.in_waiting or 1)
            except (serial.SerialException, OSError) as err:
                self._close_port()
                raise FleetError(f"{self.url}: device failed during handshake: {err}") from err
            for decoded in self._decode(chunk):
                if isinstance(decoded.message, HelloReply):
                    self.firmware = decoded.message
                    if self._configured is not None:
                        self._write_frame(port, self._configured)
                    self._set_state(LinkState.CONNECTED)
                    return decoded.message
            mismatch = self._decoder.last_version_mismatch
            if isinstance(mismatch, HelloReply):
                self._close_port()
                raise FleetError(
                    f"{self.url}: firmware {mismatch.firmware_name!r} speaks serial protocol "
                    f"version {mismatch.protocol_version}, this host speaks version "
                    f"{self.protocol_version}; update the firmware or the host"
                )

    def _run(self) -> None:
        backoff_s = self.backoff_min_s
        while not self._stop.is_set():
            port = self._port
            if port is None:
                if self._stop.wait(backoff_s):
                    return
                try:
                    port = self._open_port()
                    self._handshake(port)
                except FleetError as err:
                    with self._lock:
                        self._last_error = str(err)
                    backoff_s = min(backoff_s * 2.0, self.backoff_max_s)
                    continue
                with self._lock:
                    self._counters.reconnects += 1
                backoff_s = self.backoff_min_s
                continue
            try:
                chunk = port.read(port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as err:
                # TypeError/AttributeError: pyserial's internals after the fd went away.
                self._lost(f"{self.url}: device disconnected: {err}")
                continue
            if chunk:
                self._decode(chunk)

    def _call_back(self, callback: Callable[..., None], *args: Any) -> None:
        # A failing user callback must not kill the reader thread: log it and carry on.
        try:
            callback(*args)
        except Exception:
            with self._lock:
                self._counters.callback_errors += 1
            _log.exception("%s: callback %r failed", self.url, callback)

    def _lost(self, reason: str) -> None:
        with self._lock:
            self._last_error = reason
            self._counters.disconnects += 1
            self._pending_commands.clear()
        self._close_port()
        self._set_state(LinkState.DISCONNECTED)

    def _decode(self, chunk: bytes) -> list[Decoded]:
        now = self._clock()
        out = self._decoder.feed(chunk)
        with self._lock:
            c = self._counters
            c.bytes_rx += len(chunk)
            c.rejected = dict(self._decoder.stats.rejected)
            for decoded in out:
                c.frames_rx += 1
                self._rx_times.append(now)
                if self._rx_expected_seq is not None:
                    c.rx_seq_gaps += (decoded.seq - self._rx_expected_seq) & 0xFF
                self._rx_expected_seq = (decoded.seq + 1) & 0xFF
                self._dispatch_locked(decoded.message, now)
        if self.on_telemetry is not None:
            for decoded in out:
                if isinstance(decoded.message, Telemetry):
                    self._call_back(self.on_telemetry, decoded.message, now)
        return out

    def _dispatch_locked(self, message: Message, now: float) -> None:
        if isinstance(message, Telemetry):
            self._latest = (message, now)
            self._telemetry_count += 1
            sent = self._pending_commands.pop(message.last_command_seq, None)
            if sent is not None:
                c = self._counters
                c.rtt_last_s = now - sent
                c.rtt_sum_s += now - sent
                c.rtt_count += 1
            self._telemetry_cv.notify_all()
        elif isinstance(message, Pong):
            self._pongs[message.token] = now
            self._telemetry_cv.notify_all()
        elif isinstance(message, Fault):
            self._faults.append(message)
            self._counters.faults += 1

    def _send(self, message: Message, command: bool = False) -> int:
        port = self._port
        if port is None or self.state is not LinkState.CONNECTED:
            raise LinkDownError(f"link to {self.url} is {self.state.value}; {message!r} not sent")
        return self._write_frame(port, message, command)

    def _write_frame(self, port: Any, message: Message, command: bool = False) -> int:
        with self._write_lock:
            seq = self._tx_seq
            frame = encode(message, seq)
            self._tx_seq = (seq + 1) & 0xFF
            now = self._clock()
            try:
                port.write(frame)
            except serial.SerialTimeoutException:
                with self._lock:
                    self._counters.tx_timeouts += 1
                return seq
            except (serial.SerialException, OSError, TypeError, AttributeError) as err:
                # The reader thread notices the same failure and starts reconnecting.
                raise LinkDownError(f"{self.url}: write failed: {err}") from err
        with self._lock:
            c = self._counters
            c.frames_tx += 1
            c.bytes_tx += len(frame)
            self._tx_times.append(now)
            if command:
                self._pending_commands[seq] = now
        return seq
