"""The host side of the serial link: pyserial device, reader thread, handshake, reconnects.

`SerialLink(url).open()` opens any pyserial URL (/dev/ttyUSB0, /dev/pts/N, socket://…),
handshakes (protocol version 3, or 2 or 1 with older firmware; firmware identity, limits;
the robot's wiring corrections) and starts a reader thread that keeps the latest
telemetry and link statistics. When the device disappears the link reports it at once
(state DISCONNECTED, `on_state_change`), then keeps reopening the same URL with
exponential backoff and re-handshakes when it is back.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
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
    TELEMETRY_HZ_RANGE,
    WATCHDOG_MS_RANGE,
    WIRING_FLAGS_ALL,
    Configure,
    ConfigureReply,
    Fault,
    FaultCode,
    GetStats,
    Hello,
    HelloReply,
    Message,
    MessageId,
    Ping,
    Pong,
    SetWheelSpeeds,
    SetWiring,
    Stats,
    Stop,
    Telemetry,
    configure_in_range,
    host_to_mcu,
    max_telemetry_hz,
    wiring_names,
)
from firmware_bridge.serial_write import write_within
from fleet import defaults
from fleet.errors import FleetError

_log = logging.getLogger(__name__)


class LinkState(enum.Enum):
    CONNECTING = "connecting"
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    CLOSED = "closed"


class LinkDownError(FleetError):
    """A command was attempted while the device is not connected, or could not be sent."""


class LinkWriteTimeoutError(LinkDownError):
    """A frame could not be written within the write timeout; it may not have gone out."""


_RATE_WINDOW_S = 1.0  # frames per second are counted over this window
_REPLIES_MAX = 64  # the newest FAULTs and CONFIGURE_REPLYs kept
_RATE_TIMES_MAX = 100_000  # hard bound on the window's timestamps (100 kHz of frames)
_PONGS_MAX = 64


def validate_hello_reply(reply: HelloReply) -> None:
    """Refuse a HELLO_REPLY whose values no host can work with (FleetError naming them).

    counts_per_rev must be positive, both limits positive and finite, and the watchdog and
    telemetry rate in force inside the CONFIGURE ranges. A negative or NaN speed limit
    would otherwise turn the host's clamp into a wrong-direction or a crashing command.
    """
    problems = []
    if not reply.counts_per_rev > 0:
        problems.append(f"counts_per_rev={reply.counts_per_rev} (must be > 0)")
    for name in ("max_wheel_speed_rad_s", "max_wheel_accel_rad_s2"):
        value = getattr(reply, name)
        if not (math.isfinite(value) and value > 0):
            problems.append(f"{name}={value!r} (must be finite and > 0)")
    lo, hi = WATCHDOG_MS_RANGE
    if not lo <= reply.watchdog_ms <= hi:
        problems.append(f"watchdog_ms={reply.watchdog_ms} (must be {lo}..{hi})")
    lo, hi = TELEMETRY_HZ_RANGE
    if not lo <= reply.telemetry_hz <= hi:
        problems.append(f"telemetry_hz={reply.telemetry_hz} (must be {lo}..{hi})")
    if problems:
        raise FleetError(
            f"firmware {reply.firmware_name!r} reported unusable values in its handshake: "
            + ", ".join(problems)
            + "; refusing to command it"
        )


def wheel_speed_limit_rad_s(firmware: HelloReply | None) -> float:
    """What wheel commands are clamped to: the firmware's limit, never above the host's."""
    host_max = defaults.SERIAL_HOST_MAX_WHEEL_SPEED_RAD_S
    return host_max if firmware is None else min(firmware.max_wheel_speed_rad_s, host_max)


def limited_wheel_speeds(
    left_rad_s: float, right_rad_s: float, limit_rad_s: float
) -> tuple[tuple[float, float] | None, bool]:
    """(speeds clamped to ±limit, whether clamping changed them); (None, False) for a
    non-finite speed, which no motor controller is ever sent."""
    speeds = (float(left_rad_s), float(right_rad_s))
    if not all(math.isfinite(s) for s in speeds):
        return None, False
    left, right = (max(-limit_rad_s, min(limit_rad_s, s)) for s in speeds)
    return (left, right), (left, right) != speeds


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
    # frames lost MCU→host, from (seq − expected) mod 256, less those rejected since the
    # last good frame (a corrupted frame counts once, as its rejection)
    rx_seq_gaps: int
    rx_duplicates: int  # MCU frames of a seq already seen (a repeat, an old frame)
    disconnects: int
    reconnects: int
    commands_clamped: int
    commands_refused: int
    tx_timeouts: int  # writes that timed out (LinkWriteTimeoutError raised)
    reopen_attempts: int  # tries to reopen the device after it went away
    reopen_backoff_s: float  # the delay before the next reopen attempt
    faults: int
    wrong_direction: int  # well-formed frames of a host→MCU type from the MCU: dropped
    mcu_restarts: int  # the MCU's STATS boot counter moved on (version 2 and 3)
    # the MCU's newest STATS reply (version 2 and 3; a StatsV2 from a version-2 session)
    mcu_stats: Stats | None
    protocol_version: int | None  # of the current (or last) session, None before one
    configure_refused: int  # CONFIGURE_REPLYs (version 3) that refused a frame
    telemetry_capped: int  # handshakes whose telemetry rate was above the link's cap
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
    rx_duplicates: int = 0
    disconnects: int = 0
    reconnects: int = 0
    commands_clamped: int = 0
    commands_refused: int = 0
    tx_timeouts: int = 0
    reopen_attempts: int = 0
    faults: int = 0
    wrong_direction: int = 0
    mcu_restarts: int = 0
    configure_refused: int = 0
    telemetry_capped: int = 0
    callback_errors: int = 0
    rtt_last_s: float | None = None
    rtt_sum_s: float = 0.0
    rtt_count: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECTION_KINDS, 0))


SerialFactory = Callable[..., Any]


def checked_wiring(flags: int) -> int:
    """`flags` if they are SET_WIRING corrections (WiringFlag bits), else FleetError."""
    if not isinstance(flags, int) or not 0 <= flags <= WIRING_FLAGS_ALL:
        raise FleetError(
            f"wiring={flags!r}: must be WiringFlag bits (0..0x{WIRING_FLAGS_ALL:02X}); "
            f"bits 5-7 are reserved"
        )
    return int(flags)


class SerialLink:
    """One motor controller behind one serial URL.

    `wiring` (WiringFlag bits) are the corrections this robot's wiring needs: sent as
    SET_WIRING after every handshake (protocol version 3), before anything else; a
    firmware that speaks an older version cannot take them, and is refused.
    """

    def __init__(
        self,
        url: str,
        baudrate: int = defaults.SERIAL_BAUDRATE,
        handshake_timeout_s: float = defaults.SERIAL_HANDSHAKE_TIMEOUT_S,
        protocol_version: int = defaults.SERIAL_PROTOCOL_VERSION,
        accept_versions: tuple[int, ...] = defaults.SERIAL_SUPPORTED_PROTOCOL_VERSIONS,
        stats_interval_s: float = defaults.SERIAL_STATS_INTERVAL_S,
        backoff_min_s: float = defaults.SERIAL_REOPEN_BACKOFF_MIN_S,
        backoff_max_s: float = defaults.SERIAL_REOPEN_BACKOFF_MAX_S,
        write_timeout_s: float = defaults.SERIAL_WRITE_TIMEOUT_S,
        on_state_change: Callable[[LinkState], None] | None = None,
        on_telemetry: Callable[[Telemetry, float], None] | None = None,
        serial_factory: SerialFactory = serial.serial_for_url,
        clock: Callable[[], float] = time.monotonic,
        wiring: int = 0,
    ) -> None:
        times_s = {
            "handshake_timeout_s": handshake_timeout_s,
            "backoff_min_s": backoff_min_s,
            "backoff_max_s": backoff_max_s,
            "write_timeout_s": write_timeout_s,
            "stats_interval_s": stats_interval_s,
        }
        bad = [f"{k}={v!r}" for k, v in times_s.items() if not (0 < v < math.inf)]
        if bad or not backoff_min_s <= backoff_max_s:
            raise FleetError(
                f"serial link {url}: times must be finite and positive, backoff_min_s at most "
                f"backoff_max_s; got {', '.join(bad) or times_s}"
            )
        self.url = url
        self.wiring = checked_wiring(wiring)
        self.baudrate = baudrate
        self.handshake_timeout_s = handshake_timeout_s
        self.protocol_version = protocol_version
        self.accept_versions = tuple(sorted({protocol_version, *accept_versions}))
        self.stats_interval_s = stats_interval_s
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.write_timeout_s = write_timeout_s
        self._backoff_s = backoff_min_s
        self.on_state_change = on_state_change
        self.on_telemetry = on_telemetry
        self._serial_factory = serial_factory
        self._clock = clock
        self.firmware: HelloReply | None = None
        self.session_version: int | None = None  # the protocol version of the session
        self.wiring_in_force: int | None = None  # as the MCU's last CONFIGURE_REPLY said
        self.state = LinkState.CLOSED
        self._port: Any = None
        self._decoder = StreamDecoder(protocol_version, self.accept_versions)
        self._counters = _Counters()
        self._last_error: str | None = None
        self._lock = threading.Lock()  # counters, state, latest telemetry
        self._write_lock = threading.Lock()
        self._state_cv = threading.Condition(self._lock)
        self._telemetry_cv = threading.Condition(self._lock)
        self._latest: tuple[Telemetry, float] | None = None
        self._telemetry_count = 0
        self._faults: collections.deque[Fault] = collections.deque(maxlen=_REPLIES_MAX)
        # CONFIGURE_REPLYs, each with its number (counting from 0 since the link was made)
        self._configure_replies: collections.deque[tuple[int, ConfigureReply]] = collections.deque(
            maxlen=_REPLIES_MAX
        )
        self._configure_reply_count = 0
        # PONGs not (yet) claimed by ping(): token → arrival; bounded and aged out.
        self._pongs: collections.OrderedDict[int, float] = collections.OrderedDict()
        self._pending_commands: dict[int, float] = {}  # seq → sent; at most 256 keys
        # Arrival times within the last _RATE_WINDOW_S, trimmed on every append.
        self._rx_times: collections.deque[float] = collections.deque(maxlen=_RATE_TIMES_MAX)
        self._tx_times: collections.deque[float] = collections.deque(maxlen=_RATE_TIMES_MAX)
        self._tx_seq = 0
        self._needs_delimiter = True  # send 0x00 before the first frame on a fresh port
        self._rx_expected_seq: int | None = None
        self._rx_rejected_carry = 0  # rejections before frames that took no part in the seq
        self._configured: Configure | None = None
        self._before_configure: HelloReply | None = None
        self.mcu_stats: Stats | None = None  # this session's newest STATS
        self._boot_count: int | None = None  # the last boot counter seen, any session
        self._next_stats_s = math.inf  # when to ask for STATS next (version 2 firmware only)
        self._stop = threading.Event()
        # set when the MCU restarted behind a live link (its FAULT or its boot counter says so)
        self._restart_seen = threading.Event()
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
    @property
    def max_wheel_speed_rad_s(self) -> float:
        """What commands are clamped to: the firmware's limit, never above the host's."""
        return wheel_speed_limit_rad_s(self.firmware)

    def set_wheel_speeds(self, left_rad_s: float, right_rad_s: float) -> int:
        """Send wheel-speed setpoints; return the frame's sequence byte.

        A non-finite speed is refused (FleetError, nothing is sent); a speed beyond
        `max_wheel_speed_rad_s` is clamped to it and counted. Raises LinkDownError when
        the device is away, LinkWriteTimeoutError when the frame could not be written
        within `write_timeout_s` (then it may not have reached the firmware).
        """
        speeds, clamped = limited_wheel_speeds(left_rad_s, right_rad_s, self.max_wheel_speed_rad_s)
        if speeds is None:
            with self._lock:
                self._counters.commands_refused += 1
            raise FleetError(
                f"refused non-finite wheel speeds {(left_rad_s, right_rad_s)} rad/s; "
                "nothing was sent"
            )
        if clamped:
            with self._lock:
                self._counters.commands_clamped += 1
        return self._send(SetWheelSpeeds(*speeds), command=True)

    def stop(self) -> int:
        """Brake both wheels now."""
        return self._send(Stop(), command=True)

    def configure(
        self, watchdog_s: float, telemetry_hz: float, timeout_s: float | None = None
    ) -> ConfigureReply | None:
        """Set watchdog timeout and telemetry rate; re-applied after every reconnect.

        `link.firmware` follows the values at once, then what the MCU says is in force: its
        CONFIGURE_REPLY (version 3), or its FAULT if it refuses (version 2). With
        `timeout_s`, a version-3 session waits for the reply and returns it, and raises
        FleetError if the MCU refused the values or did not answer in time.
        """
        if not (math.isfinite(watchdog_s) and math.isfinite(telemetry_hz)):
            raise FleetError(
                f"configure: non-finite watchdog_s={watchdog_s!r} or "
                f"telemetry_hz={telemetry_hz!r}; nothing was sent"
            )
        watchdog_ms, telemetry_hz_int = round(watchdog_s * 1000), round(telemetry_hz)
        # the frame carries whole milliseconds and whole hertz: refuse what it cannot carry
        if abs(watchdog_ms - watchdog_s * 1000) > 1e-6 or telemetry_hz_int != telemetry_hz:
            raise FleetError(
                f"configure: watchdog_s={watchdog_s!r} must be a whole number of milliseconds "
                f"and telemetry_hz={telemetry_hz!r} a whole number of hertz; nothing was sent"
            )
        message = Configure(watchdog_ms, telemetry_hz_int)
        cap_hz = self.telemetry_hz_max
        if not configure_in_range(message.watchdog_ms, message.telemetry_hz, cap_hz):
            (wlo, whi), (tlo, thi) = WATCHDOG_MS_RANGE, TELEMETRY_HZ_RANGE
            raise FleetError(
                f"watchdog_s must be in {wlo / 1000}..{whi / 1000} and telemetry_hz in "
                f"{tlo}..{min(thi, cap_hz)} (at most what {self.baudrate} baud carries, "
                f"or the firmware accepts); got {watchdog_s!r}, {telemetry_hz!r}; "
                "nothing was sent"
            )
        answered_before = self._configure_reply_count
        seq = self._send(message)
        self._configured = message
        self._apply_configure(message)
        if timeout_s is None or (self.session_version or 0) < 3:
            return None
        reply = self._await_configure_reply(seq, answered_before, timeout_s, "CONFIGURE")
        if reply.related_seq == seq and not reply.applied:
            raise FleetError(
                f"{self.url}: the firmware refused CONFIGURE({watchdog_ms} ms, "
                f"{telemetry_hz_int} Hz) ({_fault_name(reply.result)}); in force: "
                f"{reply.watchdog_ms} ms, {reply.telemetry_hz} Hz"
            )
        return reply

    def set_wiring(self, wiring: int, timeout_s: float = 1.0) -> ConfigureReply | None:
        """Set this robot's wiring corrections (WiringFlag bits), sent after every handshake.

        Connected to a version-3 firmware, they are sent now and the reply awaited (FleetError
        if refused or unanswered within `timeout_s`); to an older firmware, FleetError (it
        cannot correct any wiring) unless `wiring` is 0. Not connected: kept for the next
        handshake.
        """
        self.wiring = checked_wiring(wiring)
        if self.state is not LinkState.CONNECTED or self.firmware is None:
            return None
        if (self.session_version or 0) < 3:
            self._refuse_wiring_for(self.firmware)
            return None
        answered_before = self._configure_reply_count
        seq = self._send(SetWiring(self.wiring))
        reply = self._await_configure_reply(seq, answered_before, timeout_s, "SET_WIRING")
        if reply.related_seq == seq:
            self._check_wiring_reply(reply)
        return reply

    def configure_replies(self) -> list[ConfigureReply]:
        """The CONFIGURE_REPLY messages received (version 3), oldest first (the newest 64)."""
        with self._lock:
            return [reply for _, reply in self._configure_replies]

    def _await_configure_reply(
        self, seq: int, answered_before: int, timeout_s: float, what: str
    ) -> ConfigureReply:
        """The first CONFIGURE_REPLY to the frame `seq` or a later one (the MCU coalesces
        replies it cannot send yet, so a later one may stand for it)."""
        deadline = self._clock() + timeout_s
        with self._lock:
            while True:
                for number, reply in self._configure_replies:
                    if number >= answered_before and (reply.related_seq - seq) & 0xFF < 128:
                        return reply
                left = deadline - self._clock()
                if left <= 0:
                    raise FleetError(
                        f"{self.url}: no CONFIGURE_REPLY to {what} within {timeout_s} s"
                    )
                self._telemetry_cv.wait(min(left, 0.05))

    def _refuse_wiring_for(self, firmware: HelloReply) -> None:
        """FleetError if wiring corrections are asked of a firmware that cannot make them."""
        if self.wiring:
            raise FleetError(
                f"{self.url}: this robot needs wiring corrections "
                f"({wiring_names(self.wiring)}, SET_WIRING of protocol version 3), but "
                f"firmware {firmware.firmware_name!r} speaks serial protocol version "
                f"{firmware.protocol_version}; update the firmware, or rewire the robot"
            )

    def _check_wiring_reply(self, reply: ConfigureReply) -> None:
        if reply.applied and reply.wiring == self.wiring:
            return
        raise FleetError(
            f"{self.url}: the firmware refused the wiring corrections "
            f"{wiring_names(self.wiring)} (SET_WIRING 0x{self.wiring:02X}): "
            f"{_fault_name(reply.result)}, in force: {wiring_names(reply.wiring)}; "
            "refusing to command it"
        )

    @property
    def telemetry_hz_max(self) -> int:
        """The fastest telemetry rate this link configures: what the baud rate carries
        (protocol §7), and never above what a version-2 firmware said it accepts."""
        cap = max_telemetry_hz(self.baudrate)
        stats = self.mcu_stats
        return cap if stats is None else min(cap, stats.max_telemetry_hz)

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
        """The FAULT messages received, oldest first (the newest 64 are kept)."""
        with self._lock:
            return list(self._faults)

    def wait_state(self, state: LinkState, timeout_s: float) -> bool:
        """Block until the link is in `state`; False if it was not within `timeout_s`."""
        deadline = self._clock() + timeout_s
        with self._lock:
            while self.state is not state:
                left = deadline - self._clock()
                if left <= 0:
                    return False
                self._state_cv.wait(left)
            return True

    def stats(self) -> LinkStats:
        """A consistent snapshot of the link's counters (see `LinkStats`); cheap, never blocks
        on I/O. Frames per second count the frames of the last second."""
        now = self._clock()
        with self._lock:
            c = self._counters
            for times in (self._rx_times, self._tx_times):
                _trim(times, now)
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
                rx_duplicates=c.rx_duplicates,
                disconnects=c.disconnects,
                reconnects=c.reconnects,
                commands_clamped=c.commands_clamped,
                commands_refused=c.commands_refused,
                tx_timeouts=c.tx_timeouts,
                reopen_attempts=c.reopen_attempts,
                reopen_backoff_s=self._backoff_s,
                faults=c.faults,
                wrong_direction=c.wrong_direction,
                mcu_restarts=c.mcu_restarts,
                mcu_stats=self.mcu_stats,
                protocol_version=self.session_version,
                configure_refused=c.configure_refused,
                telemetry_capped=c.telemetry_capped,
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
                self.url,
                baudrate=self.baudrate,
                timeout=defaults.SERIAL_READ_TIMEOUT_S,
                write_timeout=self.write_timeout_s,
            )
        except (serial.SerialException, OSError, ValueError) as err:
            raise FleetError(f"cannot open serial device {self.url}: {err}") from err
        with self._lock:
            self._port = port
            self._decoder = StreamDecoder(self.protocol_version, self.accept_versions)
            self._rx_expected_seq = None
            self._rx_rejected_carry = 0
            self._needs_delimiter = True
            self.mcu_stats = None  # until this device answers (a version-1 one never does)
        with self._write_lock:
            # Every session starts at seq 0 (protocol §4): the HELLO is 0, so the MCU's
            # last_command_seq 0 after it means "no command of this session applied yet".
            self._tx_seq = 0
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
        frame, rest = self._await_hello_reply(port, self.protocol_version)
        reply = frame.message
        assert isinstance(reply, HelloReply)
        if reply.protocol_version < SetWiring.SINCE_VERSION:
            self._refuse_wiring_for(reply)  # before a session of that version is opened
        if reply.protocol_version != self.protocol_version and reply.protocol_version >= 2:
            # An older MCU answered with its version and opened no session: a HELLO of its
            # version opens one (version 1 needs none: compatibility mode, §11).
            frame, rest = self._await_hello_reply(port, reply.protocol_version)
            reply = frame.message
            assert isinstance(reply, HelloReply)
        try:
            validate_hello_reply(reply)
        except FleetError as err:
            raise FleetError(f"{self.url}: {err}") from None
        self.firmware = reply
        self.session_version = reply.protocol_version
        self.wiring_in_force = None
        self._decoder.use_version(reply.protocol_version)  # its types and layouts from now
        if reply.protocol_version >= 3:
            frame, rest = self._await_wiring_reply(port)
        return self._handshake_done(port, frame, rest)

    def _await_hello_reply(self, port: Any, version: int) -> tuple[Decoded, list[Decoded]]:
        """Send HELLO `version` (seq 0, repeated every 0.2 s) until a HELLO_REPLY comes;
        return it and the frames after it in its chunk. FleetError on timeout/mismatch."""
        deadline = self._clock() + self.handshake_timeout_s
        next_hello = 0.0
        while True:
            now = self._handshake_clock(deadline, "no handshake reply")
            if now >= next_hello:
                # every HELLO of a handshake carries seq 0, its repetitions too (§4)
                self._handshake_write(port, Hello(version), seq=0)
                next_hello = now + defaults.SERIAL_HELLO_REPEAT_S
            decoded = self._handshake_read(port)
            for k, frame in enumerate(decoded):
                # Nothing before the reply is delivered: it is not yet known what speaks.
                if isinstance(frame.message, HelloReply):
                    return frame, decoded[k + 1 :]
            mismatch = self._decoder.last_version_mismatch
            if isinstance(mismatch, HelloReply):
                spoken = ", ".join(str(v) for v in self.accept_versions)
                raise FleetError(
                    f"{self.url}: firmware {mismatch.firmware_name!r} speaks serial protocol "
                    f"version {mismatch.protocol_version}, this host speaks version "
                    f"{spoken}; update the firmware or the host"
                )

    def _await_wiring_reply(self, port: Any) -> tuple[Decoded, list[Decoded]]:
        """(v3) Send SET_WIRING (repeated every 0.2 s) until its CONFIGURE_REPLY comes;
        return it and the frames after it. Frames before it are not delivered: they may
        show the counts of the wiring as built. FleetError if refused or unanswered."""
        deadline = self._clock() + self.handshake_timeout_s
        next_send = 0.0
        sent: set[int] = set()
        while True:
            now = self._handshake_clock(deadline, "no answer to SET_WIRING")
            if now >= next_send:
                sent.add(self._handshake_write(port, SetWiring(self.wiring)))
                next_send = now + defaults.SERIAL_HELLO_REPEAT_S
            decoded = self._handshake_read(port)
            for k, frame in enumerate(decoded):
                message = frame.message
                if (
                    isinstance(message, ConfigureReply)
                    and message.related_type == MessageId.SET_WIRING
                    and message.related_seq in sent
                ):
                    with self._lock:
                        self._on_configure_reply(message)
                    self._check_wiring_reply(message)
                    return frame, decoded[k + 1 :]

    def _handshake_clock(self, deadline: float, what: str) -> float:
        if self._stop.is_set():
            raise FleetError(f"link to {self.url} was closed during the handshake")
        now = self._clock()
        if now >= deadline:
            raise FleetError(
                f"{self.url}: {what} within {self.handshake_timeout_s} s "
                f"(is a motor controller speaking this protocol at {self.baudrate} baud?)"
            )
        return now

    def _handshake_write(self, port: Any, message: Message, seq: int | None = None) -> int:
        try:
            return self._write_frame(port, message, seq=seq)
        except LinkDownError as err:
            raise FleetError(f"{self.url}: device failed during the handshake: {err}") from err

    def _handshake_read(self, port: Any) -> list[Decoded]:
        try:
            chunk = port.read(port.in_waiting or 1)
        except (serial.SerialException, OSError, TypeError, AttributeError) as err:
            raise FleetError(f"{self.url}: device failed during the handshake: {err}") from err
        decoded = self._decoder.feed(chunk)
        self._count_rx(chunk)
        return decoded

    def _handshake_done(self, port: Any, last_frame: Decoded, rest: list[Decoded]) -> HelloReply:
        """After HELLO_REPLY (and, in version 3, the wiring's reply): STATS, CONFIGURE."""
        reply = self.firmware
        assert reply is not None
        if reply.protocol_version >= 2:
            # STATS first thing: the boot counter tells a restarted MCU from a reconnection.
            self._handshake_write(port, GetStats())
            self._next_stats_s = self._clock() + self.stats_interval_s
        else:
            self._next_stats_s = math.inf
        configure = self._configured or self._capped_rate(reply)
        if configure is not None:
            self._handshake_write(port, configure)
            self._apply_configure(configure)
        now = self._clock()
        with self._lock:
            self._counters.frames_rx += 1 if last_frame.message is reply else 2
            self._rx_expected_seq = (last_frame.seq + 1) & 0xFF
            self._rx_rejected_carry = 0
            _append(self._rx_times, now)
        self._set_state(LinkState.CONNECTED)
        # Frames that came in the same chunk after the reply belong to this session.
        self._ingest(rest, now)
        return reply

    def _capped_rate(self, reply: HelloReply) -> Configure | None:
        """A CONFIGURE to this link's cap when the firmware's rate in force is above what
        the baud rate carries (§7), else None."""
        cap_hz = max_telemetry_hz(self.baudrate)
        if reply.telemetry_hz <= cap_hz:
            return None
        _log.warning(
            "%s: firmware %r sends telemetry at %d Hz, more than %d baud carries: "
            "configuring %d Hz",
            self.url, reply.firmware_name, reply.telemetry_hz, self.baudrate, cap_hz,
        )  # fmt: skip
        with self._lock:
            self._counters.telemetry_capped += 1
        return Configure(reply.watchdog_ms, cap_hz)

    def _apply_configure(self, message: Configure) -> None:
        # Keep the link's view of the firmware current (what HELLO_REPLY would say now);
        # if the MCU refuses the CONFIGURE, the values before it are still in force.
        self._before_configure = self.firmware
        if self.firmware is not None:
            self.firmware = dataclasses.replace(
                self.firmware, watchdog_ms=message.watchdog_ms, telemetry_hz=message.telemetry_hz
            )

    def _run(self) -> None:
        self._backoff_s = self.backoff_min_s
        while not self._stop.is_set():
            port = self._port
            if port is None:
                if self._stop.wait(self._backoff_s):
                    return
                with self._lock:
                    self._counters.reopen_attempts += 1
                try:
                    port = self._open_port()
                    self._handshake(port)
                except FleetError as err:
                    with self._lock:
                        self._last_error = str(err)
                        self._backoff_s = min(self._backoff_s * 2.0, self.backoff_max_s)
                    continue
                with self._lock:
                    self._counters.reconnects += 1
                    self._backoff_s = self.backoff_min_s
                continue
            try:
                if self._clock() >= self._next_stats_s and not self._write_lock.locked():
                    # only when no command is being written: the reader never waits its turn
                    self._next_stats_s = self._clock() + self.stats_interval_s
                    with contextlib.suppress(LinkWriteTimeoutError):
                        self._write_frame(port, GetStats())
                chunk = port.read(port.in_waiting or 1)
            except (
                serial.SerialException, OSError, TypeError, AttributeError, LinkDownError
            ) as err:  # fmt: skip
                # TypeError/AttributeError: pyserial's internals after the fd went away.
                self._lost(f"{self.url}: device disconnected: {err}")
                continue
            if chunk:
                self._decode(chunk)
            if self._restart_seen.is_set():
                self._restart_seen.clear()
                # The MCU restarted behind a link that stayed up (a brown-out of the motor
                # board): reopen, handshake and configure again, as after a reconnection.
                self._lost(f"{self.url}: the firmware asked for a handshake (it restarted)")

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

    def _count_rx(self, chunk: bytes) -> None:
        with self._lock:
            c = self._counters
            c.bytes_rx += len(chunk)
            c.rejected = dict(self._decoder.stats.rejected)

    def _decode(self, chunk: bytes) -> list[Decoded]:
        now = self._clock()
        out = self._decoder.feed(chunk)
        self._count_rx(chunk)
        self._ingest(out, now)
        return out

    def _ingest(self, out: list[Decoded], now: float) -> None:
        if not out:
            return
        with self._lock:
            c = self._counters
            for decoded in out:
                c.frames_rx += 1
                _append(self._rx_times, now)
                rejected = self._rx_rejected_carry + decoded.rejected_before
                if host_to_mcu(int(decoded.message.TYPE_ID)):
                    # an echo or a confused peer: never acted on, and its seq (the host's
                    # own, for an echo) says nothing about the MCU's frames
                    c.wrong_direction += 1
                    self._rx_rejected_carry = rejected
                    continue
                self._rx_rejected_carry = 0
                self._track_rx_seq(decoded.seq, rejected)
                self._dispatch_locked(decoded.message, now)
        if self.on_telemetry is not None:
            for decoded in out:
                if isinstance(decoded.message, Telemetry):
                    self._call_back(self.on_telemetry, decoded.message, now)

    def _track_rx_seq(self, seq: int, rejected: int) -> None:
        """The MCU's frames lost and repeated, by protocol §4's rules (called locked): a
        frame the decoder rejected is counted once, as its rejection."""
        c = self._counters
        if self._rx_expected_seq is not None:
            ahead = (seq - self._rx_expected_seq) & 0xFF
            if ahead >= 128:  # a repeat or an old frame: acted on, the order unchanged
                c.rx_duplicates += 1
                return
            c.rx_seq_gaps += max(0, ahead - rejected)
        self._rx_expected_seq = (seq + 1) & 0xFF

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
            pongs = self._pongs
            pongs[message.token] = now
            # Unclaimed PONGs (a ping that timed out, a firmware echoing stale tokens) age out.
            while pongs and (
                len(pongs) > _PONGS_MAX
                or next(iter(pongs.values())) < now - defaults.SERIAL_PONG_KEEP_S
            ):
                pongs.popitem(last=False)
            self._telemetry_cv.notify_all()
        elif isinstance(message, Fault):
            self._on_fault(message)
        elif isinstance(message, ConfigureReply):
            self._on_configure_reply(message)
        elif isinstance(message, Stats):
            self._on_stats(message)

    def _on_fault(self, message: Fault) -> None:
        self._faults.append(message)
        self._counters.faults += 1
        if message.code == FaultCode.HANDSHAKE_REQUIRED:
            self._restart_seen.set()
        refused = message.code == FaultCode.CONFIG_OUT_OF_RANGE
        if refused and message.related_type == MessageId.CONFIGURE and self._before_configure:
            # (v2) a CONFIGURE re-sent to a device that cannot take it (a slower link, say)
            self.firmware = self._before_configure

    def _on_configure_reply(self, message: ConfigureReply) -> None:
        # (v3) the values in force after the MCU judged a CONFIGURE or SET_WIRING
        self._configure_replies.append((self._configure_reply_count, message))
        self._configure_reply_count += 1
        if not message.applied:
            self._counters.configure_refused += 1
        if message.result == FaultCode.HANDSHAKE_REQUIRED:
            self._restart_seen.set()  # no session: it restarted
        if self.firmware is not None:
            self.firmware = dataclasses.replace(
                self.firmware, watchdog_ms=message.watchdog_ms, telemetry_hz=message.telemetry_hz
            )
        self.wiring_in_force = message.wiring
        self._telemetry_cv.notify_all()

    def _on_stats(self, message: Stats) -> None:
        if self._boot_count is not None and self._boot_count != message.boot_count:
            self._counters.mcu_restarts += 1
            if self.mcu_stats is not None:
                # It restarted within this session, behind a live link, maybe parked
                # (STOP is obeyed unhandshaken, so no FAULT may ever tell): handshake
                # and configure it again, as after a reconnection.
                self._restart_seen.set()
        self._boot_count = message.boot_count
        self.mcu_stats = message

    def _send(self, message: Message, command: bool = False) -> int:
        port = self._port
        if port is None or self.state is not LinkState.CONNECTED:
            raise LinkDownError(f"link to {self.url} is {self.state.value}; {message!r} not sent")
        return self._write_frame(port, message, command)

    def _write_frame(
        self, port: Any, message: Message, command: bool = False, seq: int | None = None
    ) -> int:
        """Write one frame with the next seq (or `seq`, from which the counter goes on)."""
        with self._write_lock:
            seq = self._tx_seq if seq is None else seq
            frame = encode(message, seq)
            if self._needs_delimiter:
                # A delimiter first: the receiver drops whatever partial frame it holds (a
                # fresh port, or the remains of a timed-out write) instead of this frame.
                frame = b"\x00" + frame
            self._tx_seq = (seq + 1) & 0xFF
            now = self._clock()
            try:
                write_within(port, frame, self.write_timeout_s)
            except serial.SerialTimeoutException as err:
                with self._lock:
                    self._counters.tx_timeouts += 1
                    self._needs_delimiter = True
                raise LinkWriteTimeoutError(
                    f"{self.url}: writing {message!r} timed out after {self.write_timeout_s} s "
                    "(the device is not accepting bytes); it may not have been sent"
                ) from err
            except (serial.SerialException, OSError, TypeError, AttributeError) as err:
                # The reader thread notices the same failure and starts reconnecting.
                raise LinkDownError(f"{self.url}: write failed: {err}") from err
            self._needs_delimiter = False
        with self._lock:
            c = self._counters
            c.frames_tx += 1
            c.bytes_tx += len(frame)
            _append(self._tx_times, now)
            if command:
                self._pending_commands[seq] = now
        return seq


def _fault_name(code: int) -> str:
    try:
        return FaultCode(code).name
    except ValueError:
        return f"result {code}"


def _trim(times: collections.deque[float], now: float) -> None:
    horizon = now - _RATE_WINDOW_S
    while times and times[0] < horizon:
        times.popleft()


def _append(times: collections.deque[float], now: float) -> None:
    times.append(now)
    _trim(times, now)
