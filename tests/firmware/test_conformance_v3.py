"""Protocol version 3 on every implementation of the robot's side (as test_conformance):
the negotiation with older hosts, CONFIGURE_REPLY and the refusals that are never lost,
the wiring corrections, and the rules version 3 settled (seq, flags, counters)."""

from __future__ import annotations

import math
import struct

import pytest
from raw_host import RawHost, raw_frame

from firmware_bridge.codec import StreamDecoder, encode
from firmware_bridge.messages import (
    Configure,
    ConfigureReply,
    Fault,
    FaultCode,
    Hello,
    HelloReply,
    Ping,
    Pong,
    SetWheelSpeeds,
    SetWiring,
    StatusFlag,
    Stop,
    Telemetry,
    WiringFlag,
)

TWO_PI = 2.0 * math.pi


@pytest.mark.parametrize("version", [1, 4])
def test_a_hello_of_a_version_it_does_not_speak_is_answered_with_its_highest(host, version):
    mark = host.mark()
    host.send(Hello(version), seq=0)
    assert host.wait(HelloReply, since=mark).protocol_version == 3
    mark = host.mark()
    host.send(SetWheelSpeeds(1.0, 1.0), seq=1)
    assert host.wait(Fault, since=mark).code == FaultCode.HANDSHAKE_REQUIRED  # no session


def test_a_version_2_host_gets_a_version_2_session(host):
    host.decoder = StreamDecoder(2)  # the older host's own decoder: version-2 layouts
    mark = host.mark()
    host.send(Hello(2), seq=0)
    host.seq = 1
    assert host.wait(HelloReply, since=mark).protocol_version == 2
    host.send_bytes(raw_frame(0x07, host.seq, bytes([0x01])))  # SET_WIRING: unknown in v2
    host.seq += 1
    mark = host.mark()
    host.send(Configure(5, 50))  # refused the version-2 way: a FAULT
    assert host.wait(Fault, since=mark).code == FaultCode.CONFIG_OUT_OF_RANGE
    stats = host.stats()  # decoded with the 34-byte layout, or it would not arrive
    assert stats.rx_unknown_type == 1
    host.pump(0.1)
    assert host.decoder.stats.rejected_total == 0  # nothing of version 3 was sent


def test_configure_is_confirmed_and_never_lost_after_a_flood_of_bad_commands(host):
    host.handshake()
    nan = struct.pack("<ff", math.nan, 1.0)
    host.send_bytes(b"".join(raw_frame(0x02, seq, nan) for seq in range(1, 7)))  # six bad
    mark = host.mark()
    host.send_bytes(encode(Configure(5, 50), 7))  # out of range: its answer still comes
    refused = host.wait(ConfigureReply, since=mark)
    assert (refused.result, refused.related_seq) == (FaultCode.CONFIG_OUT_OF_RANGE, 7)
    mark = host.mark()
    host.send_bytes(b"".join(encode(Configure(300, 20 + k), 8 + k) for k in range(10)))
    host.pump(0.8)  # ten at once: the bucket's burst, then the newest, coalesced
    replies = host.of(ConfigureReply, mark)
    assert len(replies) < 10 and replies[-1].related_seq == 17
    assert (replies[-1].result, replies[-1].telemetry_hz) == (0, 29)
    assert host.stats().faults_suppressed >= 10 - len(replies)


def test_refusals_before_the_handshake_are_never_lost(host):
    mark = host.mark()
    host.send_bytes(b"".join(encode(SetWheelSpeeds(1.0, 1.0), seq) for seq in range(12)))
    host.pump(0.5)
    faults = host.of(Fault, mark)
    assert all(f.code == FaultCode.HANDSHAKE_REQUIRED for f in faults)
    assert faults and faults[-1].related_seq == 11  # the newest refusal always reported


def test_duplicates_and_corrupted_frames_are_not_gaps(host):
    host.handshake()
    host.send_bytes(encode(Ping(1), 1) * 2)  # one frame written twice
    damaged = bytearray(encode(Ping(2), 2))
    damaged[3] ^= 0x20
    host.send_bytes(bytes(damaged))  # seq 2: rejected
    mark = host.mark()
    host.send_bytes(encode(Ping(3), 3) + encode(Ping(7), 7))  # 4, 5, 6 never came
    host.wait(Pong, since=mark, where=lambda p: p.token == 7)
    host.seq = 8
    stats = host.stats()
    assert (stats.rx_duplicates, stats.rx_seq_gaps, stats.rx_bad_crc) == (1, 3, 1)
    assert len(host.of(Pong)) == 4  # the repeated frame was acted on too


def test_a_watchdog_trip_stops_and_stop_clears_the_trip(host):
    host.handshake()
    host.send(Configure(50, 100))
    host.send(SetWheelSpeeds(1.0, 1.0))
    tripped = host.telemetry(where=lambda t: bool(t.status & StatusFlag.WATCHDOG_TRIPPED))
    assert tripped.status & StatusFlag.STOPPED
    seq = host.send(Stop())
    back = host.telemetry(where=lambda t: t.last_command_seq == seq)
    assert back.status & StatusFlag.STOPPED and not back.status & StatusFlag.WATCHDOG_TRIPPED
    stats = host.stats()
    assert stats.watchdog_trips >= 1  # this one (and boot's own, had it come first)
    assert stats.frames_rx >= 5  # the handshake, the commands, and this GET_STATS


def test_wiring_corrections_make_a_mis_wired_robot_drive_right(device, tmp_path):
    """A robot whose left motor and right encoder are wired backwards, corrected by the
    host after its handshake: both wheels reach their setpoints, forward and counting up."""
    device.boot(motor_reversed=("L",), encoder_reversed=("R",))
    host = RawHost(device.path)
    try:
        reply = host.handshake()
        mark = host.mark()
        flags = WiringFlag.LEFT_MOTOR_REVERSED | WiringFlag.RIGHT_ENCODER_REVERSED
        host.send(SetWiring(int(flags)))
        applied = host.wait(ConfigureReply, since=mark)
        assert (applied.result, applied.wiring) == (0, int(flags))
        end_speeds = _drive(host, reply, 3.0, 3.0)
        assert end_speeds[0] == pytest.approx(3.0, abs=0.45), end_speeds
        assert end_speeds[1] == pytest.approx(3.0, abs=0.45), end_speeds
        host.send(Stop())
    finally:
        host.close()


def _drive(host: RawHost, reply: HelloReply, left: float, right: float) -> tuple[float, float]:
    import time

    def command_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            host.send(SetWheelSpeeds(left, right))
            host.pump(0.02)

    command_for(0.6)
    a = host.of(Telemetry)[-1]
    command_for(0.4)
    b = host.of(Telemetry)[-1]
    dt_s = (b.mcu_time_us - a.mcu_time_us) * 1e-6
    per_rad = reply.counts_per_rev / TWO_PI
    return ((b.ticks_left - a.ticks_left) / per_rad / dt_s,
            (b.ticks_right - a.ticks_right) / per_rad / dt_s)  # fmt: skip
