"""Renders the message section of docs/protocol.md (field tables and hex test vectors).

The tables and vectors come from `firmware_bridge.messages` and the codec, so the document
cannot drift from the code: the test suite re-renders this section and compares, and
decodes every vector it finds in the document. Rewrite the section after a change with
`uv run python -m firmware_bridge.protocol_doc docs/protocol.md`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from firmware_bridge.cobs import cobs_encode
from firmware_bridge.codec import encode
from firmware_bridge.messages import (
    ALL_MESSAGES,
    OLDER_LAYOUTS,
    Configure,
    ConfigureReply,
    Fault,
    FaultCode,
    GetStats,
    Hello,
    HelloReply,
    Message,
    Ping,
    Pong,
    SetWheelSpeeds,
    SetWiring,
    Stats,
    StatsV2,
    StatusFlag,
    Stop,
    Telemetry,
    WiringFlag,
)
from fleet import doc_sections

BEGIN = "<!-- BEGIN GENERATED: messages (firmware_bridge/protocol_doc.py) -->"
END = "<!-- END GENERATED: messages -->"

_TYPE_NAMES = {
    "B": "u8",
    "H": "u16",
    "I": "u32",
    "i": "i32",
    "f": "f32",
    "8s": "u8[8]",
}
_SIZES = {"B": 1, "H": 2, "I": 4, "i": 4, "f": 4, "8s": 8}

_WIRING_EXAMPLE = int(WiringFlag.LEFT_MOTOR_REVERSED | WiringFlag.SWAPPED)  # 0x11

# One vector per message of version 3: (seq, message). Values are exact in float32.
VECTORS: tuple[tuple[int, Message], ...] = (
    (0, Hello(3)),
    (1, SetWheelSpeeds(1.5, -2.25)),
    (2, Stop()),
    (3, Configure(200, 100)),
    (4, Ping(0xDEADBEEF)),
    (5, GetStats()),
    (9, SetWiring(_WIRING_EXAMPLE)),
    (0, HelloReply(3, 1, 0, "fleetsim", 1440, 20.0, 60.0, 200, 100)),
    (
        5,
        Telemetry(
            mcu_time_us=1_000_000,
            ticks_left=-1,
            ticks_right=1440,
            gyro_x_rad_s=0.0,
            gyro_y_rad_s=0.0,
            gyro_z_rad_s=0.5,
            accel_x_m_s2=0.25,
            accel_y_m_s2=0.0,
            accel_z_m_s2=9.8125,
            status=int(StatusFlag.WATCHDOG_TRIPPED),
            last_command_seq=1,
        ),
    ),
    (6, Pong(0xDEADBEEF, 1_000_500)),
    (7, Fault(int(FaultCode.NON_FINITE_COMMAND), 0x02, 9, 1_000_600)),
    (8, Stats(7, 1_000_700, 196, 1234, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11)),
    (9, ConfigureReply(0, 0x04, 3, 200, 100, _WIRING_EXAMPLE)),
)
# The frames that differ in a version-2 session (every other vector is the same there),
# so that a version-2 implementation can still be checked: decode them as version 2.
V2_VECTORS: tuple[tuple[int, Message], ...] = (
    (0, Hello(2)),
    (0, HelloReply(2, 1, 0, "fleetsim", 1440, 20.0, 60.0, 200, 100)),
    (8, StatsV2(7, 1_000_700, 196, 1234, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10)),
)


def _direction(cls: type) -> str:
    return "host → MCU" if int(cls.TYPE_ID) < 0x80 else "MCU → host"


def _older(cls: type) -> list[type]:
    """The older layouts of `cls`'s type."""
    return [o for o in OLDER_LAYOUTS if o.TYPE_ID == cls.TYPE_ID]


def _since(cls: type) -> int:
    return min(c.SINCE_VERSION for c in (cls, *_older(cls)))


def _payload_bytes(cls: type) -> str:
    older = _older(cls)
    sizes = [f"{cls.STRUCT.size}"]
    sizes += [f"{o.STRUCT.size} in a version-{o.UNTIL_VERSION} session" for o in older]
    return sizes[0] + (f" ({', '.join(sizes[1:])})" if older else "")


def _frame_bytes(cls: type) -> str:
    older = _older(cls)
    return f"{cls.STRUCT.size + 6}" + "".join(f" ({o.STRUCT.size + 6})" for o in older)


def _field_table(cls: type) -> list[str]:
    if not cls.FIELDS:
        return ["No payload."]
    lines = ["| offset | field | type | unit | meaning |", "| --- | --- | --- | --- | --- |"]
    offset = 0
    for f in cls.FIELDS:
        lines.append(f"| {offset} | `{f.name}` | {_TYPE_NAMES[f.code]} | {f.unit} | {f.meaning} |")
        offset += _SIZES[f.code]
    return lines


def _summary(cls: type) -> str:
    summary = cls.__doc__.strip().split(": ", 1)[-1]
    summary = " ".join(summary.split())
    return summary[0].upper() + summary[1:]


def _message_sections() -> list[str]:
    lines: list[str] = []
    for cls in ALL_MESSAGES:
        lines += ["", f"### 0x{int(cls.TYPE_ID):02X} {cls.TYPE_ID.name} ({_direction(cls)}, "
                  f"{cls.STRUCT.size}-byte payload)", "", _summary(cls), ""]  # fmt: skip
        lines += _field_table(cls)
        for older in _older(cls):
            lines += ["", f"### 0x{int(older.TYPE_ID):02X} {older.TYPE_ID.name} in a "
                      f"version-{older.UNTIL_VERSION} session ({older.STRUCT.size}-byte payload)",
                      "", _summary(older), ""]  # fmt: skip
            lines += _field_table(older)
    return lines


def _code_tables() -> list[str]:
    lines = ["", "### Status flags (`TELEMETRY.status`)", "", "| bit value | name |"]
    lines.append("| --- | --- |")
    lines += [f"| 0x{int(flag):02X} | {flag.name} |" for flag in StatusFlag]
    lines += ["", "### Fault codes (`FAULT.code`, `CONFIGURE_REPLY.result`)", ""]
    lines += ["| code | name |", "| --- | --- |"]
    lines += [f"| {int(code)} | {code.name} |" for code in FaultCode]
    lines += ["", "### Wiring flags (`SET_WIRING.flags`, `CONFIGURE_REPLY.wiring`)", ""]
    lines += ["| bit value | name |", "| --- | --- |"]
    lines += [f"| 0x{int(flag):02X} | {flag.name} |" for flag in WiringFlag]
    lines.append("| 0x20, 0x40, 0x80 | reserved: must be 0 |")
    return lines


def _vector_lines(vectors: tuple[tuple[int, Message], ...]) -> list[str]:
    lines: list[str] = []
    for seq, message in vectors:
        wire = encode(message, seq)
        raw = _unstuffed(message, seq)
        lines += ["", f"**{message.TYPE_ID.name}**, seq {seq}: `{message!r}`", "", "```"]
        lines += [f"frame: {raw.hex(' ')}", f"wire:  {wire.hex(' ')}", "```"]
    return lines


def render_messages() -> str:
    lines = [
        "Field offsets count from the start of the payload (byte 2 of the un-stuffed "
        "frame). Frame bytes on the wire include the 6 bytes of overhead. A type of a "
        "later version than the session's is an unknown type (§2 check 5).",
        "",
        "| type | name | direction | since version | payload bytes | frame bytes on the wire |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for cls in ALL_MESSAGES:
        lines.append(
            f"| 0x{int(cls.TYPE_ID):02X} | {cls.TYPE_ID.name} | {_direction(cls)} "
            f"| {_since(cls)} | {_payload_bytes(cls)} | {_frame_bytes(cls)} |"
        )
    lines += _message_sections()
    lines += _code_tables()
    lines += ["", "## Test vectors", ""]
    lines.append(
        "For each message of version 3: the values, the unstuffed frame `type seq payload "
        "crc16_le`, and the bytes on the wire (COBS-stuffed, with the 0x00 delimiter). A "
        "compatible implementation must produce and accept exactly these bytes."
    )
    lines += _vector_lines(VECTORS)
    lines += ["", "### Version-2 vectors", ""]
    lines.append(
        "The frames that differ in a version-2 session (every other vector above is the "
        "same in version 2): a version-2 implementation, or a version-3 one in a "
        "version-2 session, must produce and accept exactly these bytes too."
    )
    lines += _vector_lines(V2_VECTORS)
    return "\n".join(lines) + "\n"


def _unstuffed(message: Message, seq: int) -> bytes:
    from firmware_bridge.cobs import cobs_decode

    raw = cobs_decode(encode(message, seq)[:-1])
    assert raw is not None and cobs_encode(raw) == encode(message, seq)[:-1]
    return raw


def generated_section(document: str) -> str:
    """The text between this module's markers in `document`."""
    return doc_sections.generated_section(document, BEGIN, END)


def rewrite(path: Path) -> None:
    doc_sections.replace_section(path, BEGIN, END, render_messages())


if __name__ == "__main__":
    rewrite(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/protocol.md"))
