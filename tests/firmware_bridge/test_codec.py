"""Codec: round trips, CRC/COBS reference values, every rejection kind, fuzz and resync."""

from __future__ import annotations

import math
import struct

import pytest
from fb_strategies import any_message, message_of, seqs
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.cobs import cobs_decode, cobs_encode
from firmware_bridge.codec import MAX_STUFFED_FRAME_BYTES, StreamDecoder, encode
from firmware_bridge.crc import CRC16_CHECK, crc16_ccitt_false, crc16_ccitt_false_bitwise
from firmware_bridge.messages import (
    ALL_MESSAGES,
    OLDER_LAYOUTS,
    Hello,
    HelloReply,
    Ping,
    SetWheelSpeeds,
    SetWiring,
    Stats,
    StatsV2,
    Stop,
    Telemetry,
    types_of_version,
    wiring_names,
)

FUZZ = settings(max_examples=150, derandomize=True, deadline=None)


def _telemetry(i: int) -> Telemetry:
    return Telemetry(i * 10_000, i * 12, -i * 13, 0.0, 0.0, 0.25, 0.0, 0.0, 9.81, 0, i % 256)


def _decode_all(data: bytes, chunk: int = 7) -> tuple[list, StreamDecoder]:
    decoder = StreamDecoder()
    out = []
    for k in range(0, len(data), chunk):
        out += decoder.feed(data[k : k + chunk])
    return out, decoder


def test_crc_check_value_is_the_published_one():
    assert crc16_ccitt_false(b"123456789") == CRC16_CHECK == 0x29B1
    assert crc16_ccitt_false_bitwise(b"123456789") == 0x29B1


@given(st.binary(max_size=300))
@settings(max_examples=100, derandomize=True, deadline=None)
def test_crc_fast_and_bitwise_agree(data):
    assert crc16_ccitt_false(data) == crc16_ccitt_false_bitwise(data)


@given(st.binary(max_size=700))
@settings(max_examples=200, derandomize=True, deadline=None)
def test_cobs_round_trip_and_no_zero(data):
    stuffed = cobs_encode(data)
    assert 0 not in stuffed
    assert len(stuffed) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(stuffed) == data


def test_cobs_known_vectors():
    # From the COBS paper / Wikipedia examples.
    assert cobs_encode(b"\x00") == b"\x01\x01"
    assert cobs_encode(b"\x00\x00") == b"\x01\x01\x01"
    assert cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert cobs_encode(b"\x11\x00\x00\x00") == b"\x02\x11\x01\x01\x01"
    assert cobs_decode(b"\x05\x11") is None  # code points past the end


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.__name__)
def test_round_trip_every_message(cls):
    @given(message_of(cls), seqs)
    @settings(max_examples=60, derandomize=True, deadline=None)
    def check(message, seq):
        frame = encode(message, seq)
        assert frame.endswith(b"\x00") and 0 not in frame[:-1]
        out, decoder = _decode_all(frame, chunk=3)
        assert [(d.seq, d.message) for d in out] == [(seq, message)]
        assert decoder.stats.rejected_total == 0

    check()


def test_frame_sizes_are_well_under_mavlink_overhead():
    command = encode(SetWheelSpeeds(1.0, 2.0), 0)
    assert len(command) == 8 + 6  # payload + type, seq, crc16, cobs code, delimiter
    assert len(encode(_telemetry(1), 0)) == 38 + 6


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e39])
def test_encoder_refuses_non_finite_wheel_speeds(bad):
    with pytest.raises(ValueError, match="finite"):
        encode(SetWheelSpeeds(bad, 0.0), 0)
    with pytest.raises(ValueError, match="finite"):
        encode(SetWheelSpeeds(0.0, bad), 0)


def test_encoder_refuses_out_of_range_fields():
    with pytest.raises(ValueError):
        encode(Ping(2**32), 0)
    with pytest.raises(ValueError):
        encode(Ping(0), 256)


def _raw_frame(body: bytes) -> bytes:
    crc = crc16_ccitt_false(body)
    return cobs_encode(body + crc.to_bytes(2, "little")) + b"\x00"


@pytest.mark.parametrize(
    ("kind", "wire"),
    [
        ("bad_crc", cobs_encode(b"\x03\x01\x00\x00") + b"\x00"),
        ("bad_length", _raw_frame(b"\x02\x01" + b"\x11" * 7)),  # SET_WHEEL_SPEEDS needs 8
        ("bad_length", _raw_frame(b"\x02")),  # shorter than header + crc
        ("unknown_type", _raw_frame(b"\x7f\x01")),
        ("stuffing", b"\x09\x01\x02\x00"),
        ("oversize", b"\x55" * (MAX_STUFFED_FRAME_BYTES + 1) + b"\x00"),
        ("version", encode(HelloReply(4, 1, 0, "x", 1440, 20.0, 60.0, 200, 100), 0)),
        ("version", encode(Hello(9), 0)),
    ],
)
def test_each_rejection_is_counted_by_kind_and_the_next_frame_survives(kind, wire):
    good = encode(Stop(), 42)
    out, decoder = _decode_all(wire + good, chunk=5)
    assert [(d.seq, d.message) for d in out] == [(42, Stop())]
    assert decoder.stats.rejected[kind] == 1
    assert decoder.stats.rejected_total == 1
    assert out[0].rejected_before == 1  # what the seq rules of §4 need to know


def test_each_frame_says_how_many_were_rejected_since_the_last_good_one():
    bad = cobs_encode(b"\x03\x01\x00\x00") + b"\x00"
    wire = encode(Stop(), 1) + bad + bad + encode(Stop(), 4) + encode(Hello(9), 5)
    out, _ = _decode_all(wire + encode(Stop(), 6), chunk=1000)  # one chunk: in order anyway
    assert [(d.seq, d.rejected_before) for d in out] == [(1, 0), (4, 2), (6, 1)]


def test_a_session_switches_the_layouts_a_decoder_checks():
    stats_v2 = StatsV2(*range(14))
    decoder = StreamDecoder(3)
    assert decoder.feed(encode(stats_v2, 1)) == [] and decoder.stats.rejected["bad_length"] == 1
    decoder.use_version(2)
    assert [d.message for d in decoder.feed(encode(stats_v2, 2))] == [stats_v2]
    assert decoder.feed(encode(SetWiring(1), 3)) == []  # a version-3 type: unknown in 2
    assert decoder.stats.rejected["unknown_type"] == 1
    assert types_of_version(2)[0x85] is StatsV2 and types_of_version(3)[0x85] is Stats
    assert 0x07 not in types_of_version(2) and 0x86 in types_of_version(3)
    assert Stats(*range(15)).in_layout_of(2) == stats_v2


def test_version_mismatch_is_remembered_for_the_error_message():
    decoder = StreamDecoder(protocol_version=1)
    decoder.feed(encode(HelloReply(3, 1, 0, "x", 1440, 20.0, 60.0, 200, 100), 0))
    assert isinstance(decoder.last_version_mismatch, HelloReply)
    assert decoder.last_version_mismatch.protocol_version == 3


def test_oversize_garbage_split_across_chunks_is_counted_once():
    decoder = StreamDecoder()
    for _ in range(10):
        assert decoder.feed(b"\x55" * 50) == []
    out = decoder.feed(b"\x00" + encode(Stop(), 1))
    assert [d.message for d in out] == [Stop()]
    assert decoder.stats.rejected["oversize"] == 1


def _no_nan(message) -> bool:
    return not any(isinstance(v, float) and math.isnan(v) for v in message.__getstate__())


def _assert_genuine(out, data: bytes) -> None:
    """Every yielded frame must really be on the wire, with a correct CRC."""
    for d in out:
        if _no_nan(d.message):
            assert encode(d.message, d.seq)[:-1] in data


@given(st.binary(max_size=2000), st.integers(1, 64))
@FUZZ
def test_random_bytes_never_raise_and_yield_only_genuine_frames(data, chunk):
    out, decoder = _decode_all(data, chunk)
    _assert_genuine(out, data)
    assert decoder.stats.bytes_in == len(data)


@given(
    st.lists(st.tuples(any_message, seqs), min_size=1, max_size=8),
    st.binary(max_size=600),
    st.lists(st.tuples(any_message, seqs), min_size=1, max_size=8),
    st.integers(1, 50),
)
@FUZZ
def test_resync_after_garbage_receives_every_later_frame(before, garbage, after, chunk):
    wire_before = b"".join(encode(m, s) for m, s in before)
    wire_after = b"".join(encode(m, s) for m, s in after)
    from_garbage, _ = _decode_all(garbage + b"\x00")
    out, _ = _decode_all(wire_before + garbage + b"\x00" + wire_after, chunk)
    expected = before + [(d.message, d.seq) for d in from_garbage] + after
    assert [(d.message, d.seq) for d in out] == expected


@given(
    st.lists(st.tuples(any_message, seqs), min_size=3, max_size=8),
    st.data(),
)
@FUZZ
def test_bit_flips_and_truncations_lose_only_the_damaged_frame(frames, data):
    wires = [encode(m, s) for m, s in frames]
    victim = data.draw(st.integers(0, len(wires) - 1))
    damaged = bytearray(wires[victim][:-1])  # keep its delimiter intact
    if data.draw(st.booleans()):
        bit = data.draw(st.integers(0, len(damaged) * 8 - 1))
        damaged[bit // 8] ^= 1 << (bit % 8)
    else:
        damaged = damaged[: data.draw(st.integers(0, len(damaged) - 1))]
    wire = b"".join(wires[:victim]) + bytes(damaged) + b"\x00" + b"".join(wires[victim + 1 :])
    out, decoder = _decode_all(wire, chunk=data.draw(st.integers(1, 40)))
    got = [(d.message, d.seq) for d in out]
    # A flip that turns a byte into 0x00 splits the victim in two; either way, every other
    # frame arrives in order and nothing that differs from what was sent is accepted.
    assert got == frames[:victim] + frames[victim + 1 :]
    assert decoder.stats.rejected_total >= 1 or len(damaged) == 0


def test_every_struct_layout_is_little_endian_and_fixed():
    for cls in (*ALL_MESSAGES, *OLDER_LAYOUTS):
        assert cls.STRUCT.format.startswith("<")
        assert struct.calcsize(cls.STRUCT.format) == cls.STRUCT.size


def test_wiring_flags_are_named():
    assert wiring_names(0x11) == "LEFT_MOTOR_REVERSED|SWAPPED"
    assert wiring_names(0) == "none"
    assert wiring_names(0x21) == "LEFT_MOTOR_REVERSED|reserved bits 0x20"
