"""docs/protocol.md matches the code: generated section, check value, and every hex vector."""

from __future__ import annotations

import re
from pathlib import Path

from firmware_bridge.cobs import cobs_decode
from firmware_bridge.codec import MAX_STUFFED_FRAME_BYTES, StreamDecoder, encode
from firmware_bridge.crc import CRC16_CHECK, crc16_ccitt_false_bitwise
from firmware_bridge.messages import ALL_MESSAGES
from firmware_bridge.protocol_doc import V2_VECTORS, VECTORS, generated_section, render_messages

DOC = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text(encoding="utf-8")


def _hex_lines(label: str) -> list[bytes]:
    return [bytes.fromhex(m) for m in re.findall(rf"^{label}:\s+([0-9a-f ]+)$", DOC, re.M)]


def test_generated_section_is_up_to_date():
    # If this fails: uv run python -m firmware_bridge.protocol_doc docs/protocol.md
    assert generated_section(DOC) == render_messages()


def test_every_message_has_a_vector_in_the_document():
    wires = _hex_lines("wire")
    assert len(wires) == len(VECTORS) + len(V2_VECTORS)
    types = {w[0] for w in (cobs_decode(x[:-1]) for x in wires[: len(VECTORS)]) if w}
    assert {int(cls.TYPE_ID) for cls in ALL_MESSAGES} == types
    # the version-2 ones: what differs in a version-2 session
    assert [type(m).__name__ for _, m in V2_VECTORS] == ["Hello", "HelloReply", "StatsV2"]


def test_document_vectors_decode_to_the_shared_table_and_re_encode_byte_for_byte():
    wires = _hex_lines("wire")
    frames = _hex_lines("frame")
    got = []
    for version, vectors, start in ((3, VECTORS, 0), (2, V2_VECTORS, len(VECTORS))):
        decoder = StreamDecoder(version)  # each in the layouts of its session's version
        for k, (seq, message) in enumerate(vectors, start=start):
            wire, frame = wires[k], frames[k]
            assert cobs_decode(wire[:-1]) == frame
            # The CRC in the document is right by the bit-by-bit reference too.
            assert crc16_ccitt_false_bitwise(frame[:-2]) == int.from_bytes(frame[-2:], "little")
            got += decoder.feed(wire)
            assert encode(message, seq) == wire
    assert [(d.seq, d.message) for d in got] == [*VECTORS, *V2_VECTORS]


def test_document_states_the_crc_check_value_and_size_limits():
    assert f"0x{CRC16_CHECK:04X}" in DOC
    assert f"longer than {MAX_STUFFED_FRAME_BYTES} bytes" in DOC
    assert "CRC-16/CCITT-FALSE" in DOC and "0x1021" in DOC and "0xFFFF" in DOC


def test_the_documented_figures_are_the_codes():
    from firmware_bridge.messages import (
        FAULT_REPLIES_PER_S,
        FAULT_REPLY_BURST,
        TELEMETRY_LINK_SHARE_MAX,
        max_telemetry_hz,
    )
    from fleet import defaults

    text = " ".join(DOC.split())  # the figures as prose states them, across line breaks
    assert DOC.splitlines()[0].endswith(f"version {defaults.SERIAL_PROTOCOL_VERSION}")
    assert f"**{max_telemetry_hz(115_200)} Hz at 115200 baud**" in text
    assert f"at most {round(TELEMETRY_LINK_SHARE_MAX * 100)} % of it" in text
    assert f"a burst of at most {FAULT_REPLY_BURST}, refilled at {FAULT_REPLIES_PER_S} a" in text
    assert max_telemetry_hz(921_600) == 1000 and "1000 Hz (the range's top) from 921600" in text
    assert "every second (`fleet.defaults.SERIAL_STATS_INTERVAL_S`)" in text
    assert defaults.SERIAL_STATS_INTERVAL_S == 1.0


def test_the_document_says_what_a_version_2_session_keeps_and_what_changed():
    from firmware_bridge.messages import Stats, StatsV2

    text = " ".join(DOC.split())
    assert "## 11. Changes from version 1" in DOC and "## 12. Changes from version 2" in DOC
    assert f"STATS has the version-2 layout ({StatsV2.STRUCT.size} bytes" in text
    assert f"{Stats.STRUCT.size} bytes in a version-3 session" in text
    assert "`rx_duplicates` (version-3 layout, offset 34)" in text
    assert [f.name for f in Stats.FIELDS][:-1] == [f.name for f in StatsV2.FIELDS]
