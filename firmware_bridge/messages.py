"""Every message of the serial protocol: ids, fields with units, and fixed little-endian layouts.

This table is the single source for the codec, the simulated firmware and the message
section of docs/protocol.md (rendered by `firmware_bridge.protocol_doc`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Any, ClassVar


class MessageId(IntEnum):
    """The type byte of a frame. Host→MCU ids are below 0x80, MCU→host ids at or above."""

    HELLO = 0x01
    SET_WHEEL_SPEEDS = 0x02
    STOP = 0x03
    CONFIGURE = 0x04
    PING = 0x05
    GET_STATS = 0x06
    SET_WIRING = 0x07
    HELLO_REPLY = 0x81
    TELEMETRY = 0x82
    PONG = 0x83
    FAULT = 0x84
    STATS = 0x85
    CONFIGURE_REPLY = 0x86


class StatusFlag(IntFlag):
    """Bits of `Telemetry.status`."""

    WATCHDOG_TRIPPED = 0x01  # no valid command for watchdog_ms: wheels braked to zero
    MOTOR_FAULT = 0x02  # driver reports a fault; wheels held at zero until cleared
    SPEED_LIMITED = 0x04  # the setpoint in force was clamped to max_wheel_speed_rad_s
    # wheels held at zero by a brake the host has not lifted (boot, STOP, and in version 3
    # also the watchdog, SET_WIRING and a motor fault), until a SET_WHEEL_SPEEDS
    STOPPED = 0x08
    RX_ERROR = 0x10  # the MCU rejected at least one frame since the previous telemetry


class FaultCode(IntEnum):
    """`Fault.code`: why the MCU refused something."""

    NON_FINITE_COMMAND = 1  # a wheel speed was NaN or infinite: ignored, wheels unchanged
    CONFIG_OUT_OF_RANGE = 2  # a CONFIGURE field was outside its range: ignored
    MOTOR_FAULT = 3  # the motor driver reported a fault
    UNEXPECTED_MESSAGE = 4  # the host sent an MCU→host message type
    HANDSHAKE_REQUIRED = 5  # (v2) a SET_WHEEL_SPEEDS or CONFIGURE before the handshake: ignored


class WiringFlag(IntFlag):
    """Bits of `SetWiring.flags` and `ConfigureReply.wiring` (version 3): what the MCU
    corrects of the robot's wiring. The swap applies first, then the signs of each wheel
    as seen after the swap."""

    LEFT_MOTOR_REVERSED = 0x01  # negate the left wheel's duty
    RIGHT_MOTOR_REVERSED = 0x02  # negate the right wheel's duty
    LEFT_ENCODER_REVERSED = 0x04  # negate the left wheel's count
    RIGHT_ENCODER_REVERSED = 0x08  # negate the right wheel's count
    SWAPPED = 0x10  # the channels the MCU calls left drive and count the right wheel


WIRING_FLAGS_ALL = 0x1F  # bits 5-7 are reserved: a SET_WIRING with any of them is refused


def wiring_names(flags: int) -> str:
    """`flags` as the docs and errors write them: `LEFT_MOTOR_REVERSED|SWAPPED`, `none`,
    reserved bits as hex."""
    names = [flag.name for flag in WiringFlag if flags & flag and flag.name]
    if flags & ~WIRING_FLAGS_ALL & 0xFF:
        names.append(f"reserved bits 0x{flags & ~WIRING_FLAGS_ALL & 0xFF:02X}")
    return "|".join(names) or "none"


# The ranges a CONFIGURE (and a HELLO_REPLY's values in force) must lie in: one place for
# the host link, the simulated firmware and the document.
WATCHDOG_MS_RANGE = (10, 10_000)
TELEMETRY_HZ_RANGE = (1, 1000)
# Version 2: the telemetry stream may use at most this share of a UART's MCU→host capacity
# (the rest is for PONG, FAULT and STATS replies, and slack for clock mismatch).
TELEMETRY_LINK_SHARE_MAX = 0.75
UART_BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
# At most this many FAULT replies to refused frames are sent in a burst, and on average at
# most FAULT_REPLIES_PER_S a second; the rest are counted (STATS.faults_suppressed).
# Version 3: CONFIGURE_REPLY and FAULT HANDSHAKE_REQUIRED each have a bucket of their own
# with the same figures, and one pending reply each (coalesced, never lost).
FAULT_REPLY_BURST = 5
FAULT_REPLIES_PER_S = 20


def max_telemetry_hz(baudrate: int) -> int:
    """The fastest telemetry rate a UART at `baudrate` (8N1) carries within the share above:
    196 Hz at 115200 baud, capped at the CONFIGURE range's 1000 Hz."""
    frame_bytes = Telemetry.STRUCT.size + 6
    carried = int(baudrate / UART_BITS_PER_BYTE * TELEMETRY_LINK_SHARE_MAX / frame_bytes)
    return max(0, min(TELEMETRY_HZ_RANGE[1], carried))


def configure_in_range(
    watchdog_ms: int, telemetry_hz: int, telemetry_hz_max: int = TELEMETRY_HZ_RANGE[1]
) -> bool:
    """Whether a CONFIGURE with these values is valid (inclusive ranges above; in version 2
    the telemetry rate also at most what the link carries, `telemetry_hz_max`)."""
    (wlo, whi), (tlo, thi) = WATCHDOG_MS_RANGE, TELEMETRY_HZ_RANGE
    return wlo <= watchdog_ms <= whi and tlo <= telemetry_hz <= min(thi, telemetry_hz_max)


@dataclass(frozen=True, slots=True)
class Field:
    """One payload field as the document describes it."""

    name: str
    code: str  # struct format code, little-endian
    unit: str
    meaning: str


def _layout(fields: tuple[Field, ...]) -> struct.Struct:
    return struct.Struct("<" + "".join(f.code for f in fields))


@dataclass(frozen=True, slots=True)
class Hello:
    """Host→MCU: start of the handshake; the MCU answers with HELLO_REPLY."""

    protocol_version: int

    TYPE_ID: ClassVar[MessageId] = MessageId.HELLO
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field(
            "protocol_version",
            "B",
            "-",
            "protocol version the host asks for (this document: 3; 2 for a version-2 session)",
        ),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1  # the protocol version that added the message


@dataclass(frozen=True, slots=True)
class SetWheelSpeeds:
    """Host→MCU: wheel angular-speed setpoints; also feeds the watchdog."""

    left_rad_s: float
    right_rad_s: float

    TYPE_ID: ClassVar[MessageId] = MessageId.SET_WHEEL_SPEEDS
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("left_rad_s", "f", "rad/s", "left wheel setpoint, finite; positive drives forward"),
        Field("right_rad_s", "f", "rad/s", "right wheel setpoint, finite; positive drives forward"),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class Stop:
    """Host→MCU: brake both wheels to zero now; also feeds the watchdog."""

    TYPE_ID: ClassVar[MessageId] = MessageId.STOP
    FIELDS: ClassVar[tuple[Field, ...]] = ()
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class Configure:
    """Host→MCU: set the watchdog timeout and the telemetry rate."""

    watchdog_ms: int
    telemetry_hz: int

    TYPE_ID: ClassVar[MessageId] = MessageId.CONFIGURE
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field(
            "watchdog_ms",
            "H",
            "ms",
            f"watchdog timeout, {WATCHDOG_MS_RANGE[0]}..{WATCHDOG_MS_RANGE[1]}",
        ),
        Field(
            "telemetry_hz",
            "H",
            "Hz",
            f"telemetry rate, {TELEMETRY_HZ_RANGE[0]}..{TELEMETRY_HZ_RANGE[1]}",
        ),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class Ping:
    """Host→MCU: liveness probe; the MCU echoes the token in PONG."""

    token: int

    TYPE_ID: ClassVar[MessageId] = MessageId.PING
    FIELDS: ClassVar[tuple[Field, ...]] = (Field("token", "I", "-", "any value, echoed back"),)
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class HelloReply:
    """MCU→host: firmware identity and limits. Its layout is frozen across protocol versions."""

    protocol_version: int
    firmware_major: int
    firmware_minor: int
    firmware_name: str
    counts_per_rev: int
    max_wheel_speed_rad_s: float
    max_wheel_accel_rad_s2: float
    watchdog_ms: int
    telemetry_hz: int

    TYPE_ID: ClassVar[MessageId] = MessageId.HELLO_REPLY
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("protocol_version", "B", "-", "protocol version the firmware speaks"),
        Field("firmware_major", "B", "-", "firmware version, major"),
        Field("firmware_minor", "B", "-", "firmware version, minor"),
        Field(
            "firmware_name",
            "8s",
            "ASCII",
            "firmware name, printable ASCII, NUL-padded; 8 characters have no terminator",
        ),
        Field("counts_per_rev", "I", "counts", "encoder counts per wheel revolution, > 0"),
        Field("max_wheel_speed_rad_s", "f", "rad/s", "setpoints are clamped to ± this"),
        Field("max_wheel_accel_rad_s2", "f", "rad/s²", "wheel acceleration limit"),
        Field("watchdog_ms", "H", "ms", "watchdog timeout in force"),
        Field("telemetry_hz", "H", "Hz", "telemetry rate in force"),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1

    def wire_fields(self) -> tuple[Any, ...]:
        return (
            self.protocol_version,
            self.firmware_major,
            self.firmware_minor,
            self.firmware_name.encode("ascii"),
            self.counts_per_rev,
            self.max_wheel_speed_rad_s,
            self.max_wheel_accel_rad_s2,
            self.watchdog_ms,
            self.telemetry_hz,
        )

    @classmethod
    def from_wire(cls, fields: tuple[Any, ...]) -> HelloReply:
        name = fields[3].rstrip(b"\x00").decode("ascii", errors="replace")
        return cls(fields[0], fields[1], fields[2], name, *fields[4:])


@dataclass(frozen=True, slots=True)
class Telemetry:
    """MCU→host: sensors and state, sent at telemetry_hz."""

    mcu_time_us: int
    ticks_left: int
    ticks_right: int
    gyro_x_rad_s: float
    gyro_y_rad_s: float
    gyro_z_rad_s: float
    accel_x_m_s2: float
    accel_y_m_s2: float
    accel_z_m_s2: float
    status: int
    last_command_seq: int

    TYPE_ID: ClassVar[MessageId] = MessageId.TELEMETRY
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("mcu_time_us", "I", "µs", "MCU clock at sampling; wraps modulo 2³²"),
        Field(
            "ticks_left",
            "i",
            "counts",
            "cumulative left encoder count, rising while the wheel drives forward; wraps",
        ),
        Field(
            "ticks_right",
            "i",
            "counts",
            "cumulative right encoder count, rising while the wheel drives forward; wraps",
        ),
        Field("gyro_x_rad_s", "f", "rad/s", "body rate about x (forward)"),
        Field("gyro_y_rad_s", "f", "rad/s", "body rate about y (left)"),
        Field("gyro_z_rad_s", "f", "rad/s", "body rate about z (up), mean over the period"),
        Field("accel_x_m_s2", "f", "m/s²", "specific force along x"),
        Field("accel_y_m_s2", "f", "m/s²", "specific force along y"),
        Field("accel_z_m_s2", "f", "m/s²", "specific force along z (+9.81 at rest)"),
        Field("status", "B", "flags", "StatusFlag bits"),
        Field(
            "last_command_seq",
            "B",
            "-",
            "seq of the last SET_WHEEL_SPEEDS/STOP applied in this session, or 0",
        ),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class Pong:
    """MCU→host: answer to PING."""

    token: int
    mcu_time_us: int

    TYPE_ID: ClassVar[MessageId] = MessageId.PONG
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("token", "I", "-", "the PING's token"),
        Field("mcu_time_us", "I", "µs", "MCU clock when answering"),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class Fault:
    """MCU→host: something was refused or went wrong."""

    code: int
    related_type: int
    related_seq: int
    mcu_time_us: int

    TYPE_ID: ClassVar[MessageId] = MessageId.FAULT
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("code", "B", "-", "FaultCode"),
        Field("related_type", "B", "-", "type byte of the frame that caused it, or 0"),
        Field("related_seq", "B", "-", "seq of the frame that caused it, or 0"),
        Field("mcu_time_us", "I", "µs", "MCU clock when raised"),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class GetStats:
    """Host→MCU: (v2) ask for the MCU's boot counter and error counters; answered with STATS."""

    TYPE_ID: ClassVar[MessageId] = MessageId.GET_STATS
    FIELDS: ClassVar[tuple[Field, ...]] = ()
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 2


@dataclass(frozen=True, slots=True)
class SetWiring:
    """Host→MCU: (v3) the wiring corrections to apply; answered with CONFIGURE_REPLY."""

    flags: int

    TYPE_ID: ClassVar[MessageId] = MessageId.SET_WIRING
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("flags", "B", "flags", "WiringFlag bits; bits 5-7 reserved, must be 0"),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 3


_SATURATING = "saturates at 65535"
_STATS_V2_FIELDS = (
    Field("boot_count", "I", "-", "power-ups of this MCU, kept in non-volatile memory"),
    Field("mcu_time_us", "I", "µs", "MCU clock when answering"),
    Field("max_telemetry_hz", "H", "Hz", "the fastest telemetry rate CONFIGURE accepts"),
    Field("frames_rx", "I", "frames", "frames received that passed every check; wraps"),
    Field("rx_bad_crc", "H", "frames", f"rejected: CRC mismatch; {_SATURATING}"),
    Field("rx_bad_length", "H", "frames", f"rejected: length; {_SATURATING}"),
    Field("rx_unknown_type", "H", "frames", f"rejected: unknown type; {_SATURATING}"),
    Field("rx_stuffing", "H", "frames", f"rejected: COBS error; {_SATURATING}"),
    Field("rx_oversize", "H", "frames", f"rejected: too long; {_SATURATING}"),
    Field("rx_version", "H", "frames", f"handshakes of another version; {_SATURATING}"),
    Field("rx_seq_gaps", "H", "frames", f"host frames lost, from seq gaps; {_SATURATING}"),
    Field("faults_sent", "H", "frames", f"FAULT frames sent; {_SATURATING}"),
    Field(
        "faults_suppressed",
        "H",
        "frames",
        f"FAULTs not sent (rate limit), replies coalesced; {_SATURATING}",
    ),
    Field("watchdog_trips", "H", "-", f"watchdog expiries; {_SATURATING}"),
)


@dataclass(frozen=True, slots=True)
class Stats:
    """MCU→host: (v2) boot counter, link capacity and error counters since boot; version 3
    adds rx_duplicates."""

    boot_count: int
    mcu_time_us: int
    max_telemetry_hz: int
    frames_rx: int
    rx_bad_crc: int
    rx_bad_length: int
    rx_unknown_type: int
    rx_stuffing: int
    rx_oversize: int
    rx_version: int
    rx_seq_gaps: int
    faults_sent: int
    faults_suppressed: int
    watchdog_trips: int
    rx_duplicates: int = 0  # (v3) a version-2 session's STATS (StatsV2) does not carry it

    TYPE_ID: ClassVar[MessageId] = MessageId.STATS
    FIELDS: ClassVar[tuple[Field, ...]] = (
        *_STATS_V2_FIELDS,
        Field("rx_duplicates", "H", "frames", f"(v3) repeated or old host frames; {_SATURATING}"),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 3

    def in_layout_of(self, version: int) -> Stats:
        """This STATS as a session of protocol `version` carries it."""
        if version >= Stats.SINCE_VERSION:
            return self
        return StatsV2(*(getattr(self, f.name) for f in StatsV2.FIELDS))


@dataclass(frozen=True, slots=True)
class StatsV2(Stats):
    """MCU→host: (v2) STATS as a version-2 session carries it: the fields above but
    rx_duplicates."""

    # A `Stats` (its rx_duplicates reads 0), so that a host takes either layout alike.
    FIELDS: ClassVar[tuple[Field, ...]] = _STATS_V2_FIELDS
    SINCE_VERSION: ClassVar[int] = 2
    UNTIL_VERSION: ClassVar[int] = 2  # the last version whose sessions use this layout

    def __repr__(self) -> str:  # the fields it carries
        fields = ", ".join(f"{f.name}={getattr(self, f.name)!r}" for f in self.FIELDS)
        return f"StatsV2({fields})"


@dataclass(frozen=True, slots=True)
class ConfigureReply:
    """MCU→host: (v3) the answer to every CONFIGURE and SET_WIRING, with the values in force
    after judging it."""

    result: int
    related_type: int
    related_seq: int
    watchdog_ms: int
    telemetry_hz: int
    wiring: int

    TYPE_ID: ClassVar[MessageId] = MessageId.CONFIGURE_REPLY
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("result", "B", "-", "0: applied; else the FaultCode why not (2, 5)"),
        Field("related_type", "B", "-", "type byte of the frame answered (0x04, 0x07)"),
        Field("related_seq", "B", "-", "seq of the frame answered"),
        Field("watchdog_ms", "H", "ms", "watchdog timeout in force after it"),
        Field("telemetry_hz", "H", "Hz", "telemetry rate in force after it"),
        Field("wiring", "B", "flags", "WiringFlag bits in force after it"),
    )
    STRUCT: ClassVar[struct.Struct]
    SINCE_VERSION: ClassVar[int] = 3

    @property
    def applied(self) -> bool:
        return self.result == 0


Message = (
    Hello
    | SetWheelSpeeds
    | Stop
    | Configure
    | Ping
    | GetStats
    | SetWiring
    | HelloReply
    | Telemetry
    | Pong
    | Fault
    | Stats
    | StatsV2
    | ConfigureReply
)
ALL_MESSAGES: tuple[type[Any], ...] = (
    Hello,
    SetWheelSpeeds,
    Stop,
    Configure,
    Ping,
    GetStats,
    SetWiring,
    HelloReply,
    Telemetry,
    Pong,
    Fault,
    Stats,
    ConfigureReply,
)
# Layouts a type had in older versions, which sessions of those versions still use.
OLDER_LAYOUTS: tuple[type[Any], ...] = (StatsV2,)
for _cls in (*ALL_MESSAGES, *OLDER_LAYOUTS):
    _cls.STRUCT = _layout(_cls.FIELDS)
BY_TYPE_ID: dict[int, type[Any]] = {int(cls.TYPE_ID): cls for cls in ALL_MESSAGES}
U16_MAX = 0xFFFF


def types_of_version(version: int) -> dict[int, type[Any]]:
    """The message types a session of protocol `version` knows, by type byte, each in that
    version's layout (0x85 STATS: 34 bytes in version 2, 36 from version 3)."""
    types = {tid: cls for tid, cls in BY_TYPE_ID.items() if version >= cls.SINCE_VERSION}
    for cls in OLDER_LAYOUTS:
        if cls.SINCE_VERSION <= version <= cls.UNTIL_VERSION:
            types[int(cls.TYPE_ID)] = cls
    return types


def host_to_mcu(type_id: int) -> bool:
    """Whether a type byte is one the host sends (below 0x80)."""
    return type_id < 0x80


HANDSHAKE_TYPES = (Hello, HelloReply)
COMMAND_TYPES = (SetWheelSpeeds, Stop)
