"""One conformance suite for every implementation of the robot's side of the serial
protocol (docs/protocol.md): the Python model on a pty, the hosted C build, the AVR binary
in simavr. Each test drives a freshly booted device through a real pty with raw frames
and judges its answers; timing is judged on the MCU's own clock (`mcu_time_us`), never
through the pty. docs/firmware.md lists what an implementation does not run, and why."""

from __future__ import annotations

import math
import struct
import time

import pytest
from raw_host import VERSION, RawHost, raw_frame

from firmware_bridge.codec import encode
from firmware_bridge.messages import (
    FAULT_REPLY_BURST,
    Configure,
    ConfigureReply,
    Fault,
    FaultCode,
    Hello,
    HelloReply,
    Ping,
    Pong,
    SetWheelSpeeds,
    Stats,
    StatusFlag,
    Stop,
    Telemetry,
    max_telemetry_hz,
)
from firmware_bridge.protocol_doc import VECTORS

TWO_PI = 2.0 * math.pi


def telemetry_in_a_row(host, count: int, after_us: int = -1) -> list[Telemetry]:
    """`count` telemetry frames in a row as they came, stamped after `after_us` on the
    MCU's clock (a wait "from now" would skip one a slow host had read with the one before)."""
    mark = host.mark()
    host.telemetry(since=mark, where=lambda t: len(host.of(Telemetry, mark)) > count)
    samples = [t for t in host.of(Telemetry, mark) if t.mcu_time_us > after_us][:count]
    assert len(samples) == count
    return samples


def assert_on_schedule(samples: list[Telemetry], period_us: float, impl: str) -> None:
    """Consecutive samples keep the telemetry period on the MCU's clock: each one's
    lateness against the schedule (its origin the earliest sample's slot) is within 2 ms,
    the loop's 1 ms granularity either way. The hosted build's MCU clock is the host's
    monotonic clock and it stamps a sample when it sends it, keeping the schedule's phase,
    so a process descheduled on a loaded host sends one late and the next on time: there
    at least half are within 1 ms (a wrong period would make them later and later)."""
    slots_us = [t.mcu_time_us - k * period_us for k, t in enumerate(samples)]
    late_us = sorted(slot - min(slots_us) for slot in slots_us)
    if impl == "hosted":
        assert late_us[len(late_us) // 2] <= 1000, f"{impl}: {late_us}"
    else:
        assert late_us[-1] <= 2000, f"{impl}: {late_us}"


def test_boot_state_telemetry_period_and_the_watchdog_from_boot(host, device):
    first = host.telemetry()
    assert first.status & StatusFlag.STOPPED and first.last_command_seq == 0
    reply = host.handshake()
    assert reply.protocol_version == VERSION and reply.counts_per_rev > 0
    samples = telemetry_in_a_row(host, 11, after_us=first.mcu_time_us)
    assert_on_schedule(samples, 1e6 / reply.telemetry_hz, device.impl)
    # nothing commanded since boot: the watchdog counted from boot and has tripped by now
    tripped = host.telemetry(
        timeout_s=reply.watchdog_ms / 1000 + 2.0,
        where=lambda t: t.mcu_time_us >= reply.watchdog_ms * 1000 + 2000,
    )
    assert tripped.status & StatusFlag.WATCHDOG_TRIPPED and tripped.status & StatusFlag.STOPPED


def test_commands_before_the_handshake_are_refused_stop_ping_and_stats_obeyed(host):
    mark = host.mark()
    host.send(SetWheelSpeeds(1.0, 1.0), seq=0)
    fault = host.wait(Fault, since=mark)
    assert fault.code == FaultCode.HANDSHAKE_REQUIRED and fault.related_type == 0x02
    mark = host.mark()
    host.send(Configure(300, 20), seq=1)
    assert host.wait(Fault, since=mark).code == FaultCode.HANDSHAKE_REQUIRED
    mark = host.mark()
    host.send(Stop(), seq=2)  # obeyed; but a command seq counts only within a session
    host.pump(0.05)
    stopped = host.telemetry(since=mark)
    assert stopped.status & StatusFlag.STOPPED and stopped.last_command_seq == 0
    mark = host.mark()
    host.send(Ping(0x12345678), seq=3)
    assert host.wait(Pong, since=mark).token == 0x12345678
    assert isinstance(host.stats(), Stats)


def test_a_hello_of_another_version_is_answered_and_opens_no_session(host):
    mark = host.mark()
    host.send(Hello(1), seq=0)
    reply = host.wait(HelloReply, since=mark)
    assert reply.protocol_version == VERSION  # it says which version it speaks
    mark = host.mark()
    host.send(SetWheelSpeeds(1.0, 1.0), seq=1)
    assert host.wait(Fault, since=mark).code == FaultCode.HANDSHAKE_REQUIRED
    assert host.stats().rx_version == 1


def test_every_host_to_mcu_vector_of_the_document_is_obeyed_byte_for_byte(host, device):
    answers = {0x01: HelloReply, 0x04: ConfigureReply, 0x05: Pong, 0x06: Stats,
               0x07: ConfigureReply}  # fmt: skip
    for seq, message in VECTORS:
        if int(message.TYPE_ID) >= 0x80:
            continue  # the MCU's own frames: checked on the host's codec
        mark = host.mark()
        host.send_bytes(encode(message, seq))  # the document's exact bytes
        kind = answers.get(int(message.TYPE_ID))
        if kind is not None:
            answer = host.wait(kind, since=mark)
            if kind is Pong:
                assert answer.token == 0xDEADBEEF
            if kind is ConfigureReply:  # applied: its values are those in force
                assert answer.result == 0 and answer.related_seq == seq
        else:  # a command: in force, as the next telemetry shows
            t = host.telemetry(since=mark, where=lambda t, s=seq: t.last_command_seq == s)
            assert not t.status & StatusFlag.SPEED_LIMITED
    # CONFIGURE(200 ms, 100 Hz) took effect: telemetry 10 ms apart on the MCU clock
    assert_on_schedule(telemetry_in_a_row(host, 11), 10_000, device.impl)
    stats = host.stats()
    assert stats.rx_bad_crc == stats.rx_bad_length == stats.rx_unknown_type == 0


def test_refusals_leave_everything_as_it_was(host):
    reply = host.handshake()
    host.send(SetWheelSpeeds(2.0, 2.0))
    before = host.telemetry(where=lambda t: t.last_command_seq == 1)
    mark = host.mark()
    nan_seq, host.seq = host.seq, host.seq + 1
    host.send_bytes(raw_frame(0x02, nan_seq, struct.pack("<ff", math.nan, 1.0)))
    fault = host.wait(Fault, since=mark)
    assert (fault.code, fault.related_seq) == (FaultCode.NON_FINITE_COMMAND, nan_seq)
    mark = host.mark()
    host.send(Configure(5, 50))  # a watchdog below 10 ms
    refused = host.wait(ConfigureReply, since=mark)
    assert refused.result == FaultCode.CONFIG_OUT_OF_RANGE
    assert (refused.watchdog_ms, refused.telemetry_hz) == (reply.watchdog_ms, reply.telemetry_hz)
    mark = host.mark()
    too_fast = max_telemetry_hz(115200) + 1
    host.send(Configure(200, too_fast))
    assert host.wait(ConfigureReply, since=mark).result == FaultCode.CONFIG_OUT_OF_RANGE
    mark = host.mark()
    host.send(Telemetry(0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 9.8, 0, 0))  # the wrong way
    assert host.wait(Fault, since=mark).code == FaultCode.UNEXPECTED_MESSAGE
    after = host.telemetry(since=mark)
    assert after.last_command_seq == before.last_command_seq  # the NaN one did not count
    mark = host.mark()
    host.send(Hello(VERSION), seq=0)
    again = host.wait(HelloReply, since=mark)
    assert (again.watchdog_ms, again.telemetry_hz) == (reply.watchdog_ms, reply.telemetry_hz)


def test_wheels_reach_their_setpoints_with_the_right_signs(host):
    reply = host.handshake()
    for left, right in ((4.0, 4.0), (3.0, -3.0)):
        _command_for(host, 0.6, left, right)  # up to speed
        a = host.telemetry()
        _command_for(host, 0.4, left, right)
        b = host.telemetry()
        dt_s = (b.mcu_time_us - a.mcu_time_us) * 1e-6
        per_rad = reply.counts_per_rev / TWO_PI
        speeds = ((b.ticks_left - a.ticks_left) / per_rad / dt_s,
                  (b.ticks_right - a.ticks_right) / per_rad / dt_s)  # fmt: skip
        assert speeds[0] == pytest.approx(left, abs=0.15 * abs(left)), speeds
        assert speeds[1] == pytest.approx(right, abs=0.15 * abs(right)), speeds
    host.send(Stop())


def _command_for(host: RawHost, seconds: float, left: float, right: float) -> None:
    """A wheel command every 20 ms for `seconds`, as a host's control loop sends them."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        host.send(SetWheelSpeeds(left, right))
        host.pump(0.02)


def test_the_watchdog_trips_within_its_bound_on_the_mcu_clock(host):
    host.handshake()
    host.send(Configure(100, 100))
    host.pump(0.05)
    mark = host.mark()
    host.send_bytes(encode(Ping(7), host.seq) + encode(SetWheelSpeeds(1.0, 1.0), host.seq + 1))
    command_seq = host.seq + 1
    host.seq += 2
    pong = host.wait(Pong, since=mark)
    # the command's delimiter arrived 14 bytes (1.2 ms at 115200 baud) after the PING's
    sent_us = pong.mcu_time_us
    samples = []
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        host.pump(0.01)
        samples = [t for t in host.of(Telemetry, mark) if t.mcu_time_us > sent_us]
        if any(t.status & StatusFlag.WATCHDOG_TRIPPED for t in samples):
            break
    assert any(t.last_command_seq == command_seq for t in samples)
    first = next(t for t in samples if t.status & StatusFlag.WATCHDOG_TRIPPED)
    last_running = [t for t in samples if not t.status & StatusFlag.WATCHDOG_TRIPPED][-1]
    assert last_running.mcu_time_us - sent_us < 100_000 + 2_000 + 1_300  # not late...
    assert first.mcu_time_us - sent_us >= 100_000  # ...and never early
    assert first.mcu_time_us - sent_us <= 100_000 + 2_000 + 1_300 + 10_000  # within a sample


def test_stats_count_every_rejection_kind_and_seq_gaps(host):
    host.handshake()
    before = host.mark()
    good = encode(Ping(1), 1)
    bad_crc = bytearray(good)
    bad_crc[3] ^= 0x55
    host.send_bytes(bytes(bad_crc))
    host.send_bytes(b"\x09\x11\x22\x00")  # a COBS code past the end
    host.send_bytes(b"\x03\x01\x02\x00")  # too short for type, seq and CRC
    host.send_bytes(b"\x01" * 60 + b"\x00")  # longer than any frame
    host.send_bytes(encode(Hello(1), 2))  # another version
    mark = host.mark()
    host.send(Ping(5), seq=9)  # seq 1..8 never came: 5 of them rejected, 3 lost unseen
    pong = host.wait(Pong, since=mark)
    flagged = host.telemetry(since=before, where=lambda t: t.status & StatusFlag.RX_ERROR)
    assert flagged.status & StatusFlag.RX_ERROR
    host.seq = 10
    stats = host.stats()
    assert (stats.rx_bad_crc, stats.rx_stuffing, stats.rx_bad_length, stats.rx_oversize,
            stats.rx_version) == (1, 1, 1, 1, 1)  # fmt: skip
    assert stats.rx_seq_gaps == 3  # a rejected frame counts once, as its rejection
    assert stats.boot_count >= 1 and stats.max_telemetry_hz == max_telemetry_hz(115200)
    # reported once: the bytes came in order, so by the PONG every bad frame was handled;
    # the next telemetry reports what was left of them, and the one after it is clear
    # (the bad frames may straddle a telemetry sample: two in a row may be flagged)
    reported = host.telemetry(where=lambda t: t.mcu_time_us > pong.mcu_time_us)
    after = host.telemetry(where=lambda t: t.mcu_time_us > reported.mcu_time_us)
    assert not after.status & StatusFlag.RX_ERROR


def test_a_new_session_resets_the_command_seq_and_counts_no_lost_frames(host):
    host.handshake()
    for _ in range(5):
        host.send(SetWheelSpeeds(0.5, 0.5))
    assert host.telemetry(where=lambda t: t.last_command_seq == 5).last_command_seq == 5
    host.handshake()  # a new host: seq 0 again
    assert host.telemetry(where=lambda t: t.last_command_seq == 0).last_command_seq == 0
    assert host.stats().rx_seq_gaps == 0


def test_garbage_without_a_delimiter_costs_only_the_frame_it_is_in(host):
    host.handshake()
    mark = host.mark()
    host.send_bytes(b"\x37\x42\x99")  # a partial frame, then a whole one after it
    host.send_bytes(encode(Ping(11), host.seq))
    host.seq += 1
    host.send(Ping(12))
    assert host.wait(Pong, since=mark, where=lambda p: p.token == 12).token == 12
    assert host.stats().rx_bad_crc + host.stats().rx_stuffing >= 1


def test_fault_replies_are_limited_and_the_rest_counted(host):
    host.handshake()
    mark = host.mark()
    nan = struct.pack("<ff", math.nan, 1.0)
    host.send_bytes(b"".join(raw_frame(0x02, seq, nan) for seq in range(1, 21)))
    host.seq = 21
    host.pump(0.3)
    faults = host.of(Fault, mark)
    assert all(f.code == FaultCode.NON_FINITE_COMMAND for f in faults)
    assert FAULT_REPLY_BURST <= len(faults) <= FAULT_REPLY_BURST + 7  # 20/s refill over 0.3 s
    stats = host.stats()
    assert stats.faults_sent + stats.faults_suppressed == 20
    assert stats.faults_sent == len(faults)


def test_the_boot_counter_counts_a_restart(device, host):
    before = host.stats().boot_count
    host.close()
    device.boot()
    again = RawHost(device.path)
    try:
        assert again.stats().boot_count == before + 1
    finally:
        again.close()
