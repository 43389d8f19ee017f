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
    Configure,
    Fault,
    FaultCode,
    GetStats,
    Hello,
    HelloReply,
    Message,
    Ping,
    Pong,
    SetWheelSpeeds,
    Stats,
    StatusFlag,
    Stop,
    Telemetry,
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

# One vector per message: (seq, message). Values are exact in float32.
VECTORS: tuple[tuple[int, Message], ...] = (
    (0, Hello(2)),
    (1, SetWheelSpeeds(1.5, -2.25)),
    (2, Stop()),
    (3, Configure(200, 100)),
    (4, Ping(0xDEADBEEF)),
    (5, GetStats()),
    (0, HelloReply(2, 1, 0, "fleetsim", 1440, 20.0, 60.0, 200, 100)),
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
    (8, Stats(7, 1_000_700, 196, 1234, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10)),
)


def _direction(cls: type) -> str:
    return "host → MCU" if int(cls.TYPE_ID) < 0x80 else "MCU → host"


def render_messages() -> str:
    lines: list[str] = []
    lines.append(
        "Field offsets count from the start of the payload (byte 2 of the un-stuffed "
        "frame). Frame bytes on the wire include the 6 bytes of overhead."
    )
    lines.append("")
    lines.append("| type | name | direction | payload bytes | frame bytes on the wire |")
    lines.append("| --- | --- | --- | --- | --- |")
    for cls in ALL_MESSAGES:
        size = cls.STRUCT.size
        lines.append(
            f"| 0x{int(cls.TYPE_ID):02X} | {cls.TYPE_ID.name} | {_direction(cls)} | {size} "
            f"| {size + 6} |"
        )
    for cls in ALL_MESSAGES:
        lines.append("")
        lines.append(
            f"### 0x{int(cls.TYPE_ID):02X} {cls.TYPE_ID.name} ({_direction(cls)}, "
            f"{cls.STRUCT.size}-byte payload)"
        )
        lines.append("")
        summary = cls.__doc__.strip().splitlines()[0].split(": ", 1)[-1]
        lines.append(summary[0].upper() + summary[1:])
        lines.append("")
        if not cls.FIELDS:
            lines.append("No payload.")
            continue
        lines.append("| offset | field | type | unit | meaning |")
        lines.append("| --- | --- | --- | --- | --- |")
        offset = 0
        for f in cls.FIELDS:
            lines.append(
                f"| {offset} | `{f.name}` | {_TYPE_NAMES[f.code]} | {f.unit} | {f.meaning} |"
            )
            offset += _SIZES[f.code]
    lines.append("")
    lines.append("### Status flags (`TELEMETRY.status`)")
    lines.append("")
    lines.append("| bit value | name |")
    lines.append("| --- | --- |")
    for flag in StatusFlag:
        lines.append(f"| 0x{int(flag):02X} | {flag.name} |")
    lines.append("")
    lines.append("### Fault codes (`FAULT.code`)")
    lines.append("")
    lines.append("| code | name |")
    lines.append("| --- | --- |")
    for code in FaultCode:
        lines.append(f"| {int(code)} | {code.name} |")
    lines.append("")
    lines.append("## Test vectors")
    lines.append("")
    lines.append(
        "For each message: the values, the unstuffed frame `type seq payload crc16_le`, and "
        "the bytes on the wire (COBS-stuffed, with the 0x00 delimiter). A compatible "
        "implementation must produce and accept exactly these bytes."
    )
    for seq, message in VECTORS:
        wire = encode(message, seq)
        raw = _unstuffed(message, seq)
        lines.append("")
        lines.append(f"**{message.TYPE_ID.name}**, seq {seq}: `{message!r}`")
        lines.append("")
        lines.append("```")
        lines.append(f"frame: {raw.hex(' ')}")
        lines.append(f"wire:  {wire.hex(' ')}")
        lines.append("```")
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
