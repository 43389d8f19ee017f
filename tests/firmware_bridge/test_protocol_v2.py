"""What version 2 of the serial protocol adds and pins down (docs/protocol.md), on the pure
firmware model and through the real serial link to the simulated firmware on a pty. Where
version 3 changed a rule, the test runs the model as a version-2 firmware (test_protocol_v3
has the version-3 rule)."""

from __future__ import annotations

import contextlib
import dataclasses
import math

import pytest
from waiting import eventually

from firmware_bridge.codec import Decoded, encode
from firmware_bridge.link import LinkState, SerialLink
from firmware_bridge.messages import (
    FAULT_REPLIES_PER_S,
    FAULT_REPLY_BURST,
    Configure,
    Fault,
    FaultCode,
    GetStats,
    Hello,
    Ping,
    Pong,
    SetWheelSpeeds,
    Stats,
    StatsV2,
    StatusFlag,
    Stop,
    max_telemetry_hz,
)
from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.model import FirmwareModel
from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer
from fleet import defaults
from fleet.errors import FleetError


def _model(**config: object) -> FirmwareModel:
    return FirmwareModel(dataclasses.replace(FirmwareConfig().noiseless(), **config))


def _send(model: FirmwareModel, message: object, seq: int) -> list:
    return model.handle(Decoded(seq, message))


# --- boot state and the handshake --------------------------------------------------------------
def test_boot_state_is_stopped_unhandshaken_and_counting_from_zero():
    m = _model()
    (first, *_) = m.advance_to(20_000)
    assert first.mcu_time_us == 10_000  # the clock starts at 0 at boot, first frame 1 period on
    assert first.status == StatusFlag.STOPPED and first.last_command_seq == 0
    assert not m.handshaken
    # the watchdog counts from boot: tripped 200 ms in, with nothing ever commanded
    frames = m.advance_to(201_000)
    assert frames[-1].status == StatusFlag.STOPPED | StatusFlag.WATCHDOG_TRIPPED


@pytest.mark.parametrize("version", [2, 3])
def test_commands_before_the_handshake_are_refused_but_stop_and_ping_are_obeyed(version):
    m = _model(protocol_version=version)
    (fault,) = _send(m, SetWheelSpeeds(5.0, 5.0), 1)
    assert isinstance(fault, Fault) and fault.code == FaultCode.HANDSHAKE_REQUIRED
    assert (fault.related_type, fault.related_seq) == (0x02, 1)
    (fault,) = _send(m, Configure(300, 50), 2)
    assert fault.code == FaultCode.HANDSHAKE_REQUIRED and m.watchdog_ms == 200
    assert m.left.setpoint_rad_s == 0.0 and m.last_command_seq == 0
    assert _send(m, Stop(), 3) == []  # stopping is always safe
    # version 3: last_command_seq counts commands of a session only
    assert m.last_command_seq == (3 if version == 2 else 0)
    (pong,) = _send(m, Ping(7), 4)
    assert isinstance(pong, Pong) and pong.token == 7
    _send(m, Hello(2), 0)
    assert m.last_command_seq == 0  # a HELLO starts a host session
    assert _send(m, SetWheelSpeeds(5.0, 5.0), 1) == [] and m.left.setpoint_rad_s == 5.0


def test_a_version_1_firmware_obeys_without_a_handshake_and_does_not_know_get_stats():
    m = _model(protocol_version=1)
    assert _send(m, SetWheelSpeeds(5.0, 5.0), 1) == [] and m.left.setpoint_rad_s == 5.0
    replies = m.receive(encode(GetStats(), 2))
    assert replies == [] and m.decoder.stats.rejected["unknown_type"] == 1


def test_a_hello_of_another_version_is_answered_and_does_not_open_the_session():
    m = _model(protocol_version=2)
    (reply,) = m.receive(encode(Hello(1), 0))
    assert reply.protocol_version == 2 and not m.handshaken
    assert m.decoder.stats.rejected["version"] == 1
    # every one of them is answered, also several in one read
    replies = m.receive(encode(Hello(1), 1) + encode(Hello(3), 2) + encode(Ping(5), 3))
    assert [type(r).__name__ for r in replies] == ["Pong", "HelloReply", "HelloReply"]


# --- commands ----------------------------------------------------------------------------------
def _handshaken(**config: object) -> FirmwareModel:
    m = _model(**config)
    _send(m, Hello(m.config.protocol_version), 0)
    return m


def test_a_partly_non_finite_command_is_refused_whole():
    m = _handshaken()
    _send(m, SetWheelSpeeds(2.0, 3.0), 1)
    (fault,) = _send(m, SetWheelSpeeds(9.0, math.nan), 2)
    assert fault.code == FaultCode.NON_FINITE_COMMAND
    assert (m.left.setpoint_rad_s, m.right.setpoint_rad_s, m.last_command_seq) == (2.0, 3.0, 1)


def test_speed_limited_clears_on_a_command_within_limits_on_stop_and_on_the_watchdog():
    limit = FirmwareConfig().max_wheel_speed_rad_s

    def flags_after(*messages: object) -> StatusFlag:
        m = _handshaken()
        for seq, message in enumerate(messages, start=1):
            _send(m, message, seq)
        return m.status

    over = SetWheelSpeeds(2 * limit, 0.0)
    assert flags_after(over) & StatusFlag.SPEED_LIMITED
    assert not flags_after(over, SetWheelSpeeds(1.0, 1.0)) & StatusFlag.SPEED_LIMITED
    assert not flags_after(over, Stop()) & StatusFlag.SPEED_LIMITED
    m = _handshaken()
    _send(m, over, 1)
    m.advance_to(m.time_us + 250_000)
    assert m.status & StatusFlag.WATCHDOG_TRIPPED and not m.status & StatusFlag.SPEED_LIMITED


def test_the_watchdog_trips_within_one_ms_of_its_timeout_and_brakes_at_once():
    m = _handshaken()
    _send(m, SetWheelSpeeds(10.0, 10.0), 1)
    m.advance_to(199_000)
    assert not m.status & StatusFlag.WATCHDOG_TRIPPED and m.left.speed_rad_s > 5.0
    m.advance_to(201_000)
    assert m.status & StatusFlag.WATCHDOG_TRIPPED
    assert (m.left.speed_rad_s, m.right.speed_rad_s) == (0.0, 0.0)  # no ramp down
    assert m.stats().watchdog_trips == 1


def test_positive_ticks_mean_forward():
    m = _handshaken()
    _send(m, SetWheelSpeeds(5.0, 5.0), 1)
    frames = m.advance_to(150_000)
    assert frames[-1].ticks_left > 0 and frames[-1].ticks_right > 0 and m.pose.x_m > 0


def test_telemetry_rates_the_baud_rate_cannot_carry_are_refused():
    assert max_telemetry_hz(115_200) == 196  # 11,520 B/s · 75 % / 44 B
    m = _handshaken(protocol_version=2)
    (fault,) = _send(m, Configure(200, 197), 1)
    assert fault.code == FaultCode.CONFIG_OUT_OF_RANGE and m.telemetry_hz == 100
    assert _send(m, Configure(200, 196), 2) == [] and m.telemetry_hz == 196
    fast = _handshaken(protocol_version=2, baudrate=921_600)
    assert _send(fast, Configure(200, 1000), 1) == [] and fast.telemetry_hz == 1000
    with pytest.raises(FleetError, match="more than 115200 baud carries"):
        FirmwareConfig(telemetry_hz=500, protocol_version=2)  # version 3 clamps it


def test_a_flood_of_bad_commands_gets_a_bounded_number_of_fault_replies():
    m = _handshaken()
    bad = SetWheelSpeeds(math.inf, 0.0)
    burst = [r for k in range(100) for r in _send(m, bad, k % 256)]
    assert len(burst) == FAULT_REPLY_BURST
    m.advance_to(m.time_us + 1_000_000)  # a second later the budget has refilled
    later = [r for k in range(100) for r in _send(m, bad, k % 256)]
    assert len(later) == FAULT_REPLY_BURST  # the bucket holds no more than one burst
    stats = m.stats()
    assert stats.faults_sent == 2 * FAULT_REPLY_BURST
    assert stats.faults_suppressed == 200 - 2 * FAULT_REPLY_BURST
    # at a steady 100 bad frames a second, about FAULT_REPLIES_PER_S replies a second
    m2 = _handshaken()
    sent = 0
    for k in range(1000):
        m2.advance_to(m2.time_us + 10_000)
        sent += len(_send(m2, bad, k % 256))
    assert FAULT_REPLIES_PER_S * 10 <= sent <= FAULT_REPLIES_PER_S * 10 + FAULT_REPLY_BURST


def test_an_mcu_to_host_type_from_the_host_is_refused():
    m = _handshaken()
    (fault,) = _send(m, Stats(*([0] * 15)), 1)
    assert fault.code == FaultCode.UNEXPECTED_MESSAGE and fault.related_type == 0x85


# --- STATS -------------------------------------------------------------------------------------
def test_stats_count_every_rejection_kind_seq_gaps_and_the_boot_counter():
    m = _model(boot_count=41, protocol_version=2)
    m.receive(encode(Hello(2), 0))
    m.receive(encode(Stop(), 1)[:-3] + b"\x55\x55\x00")  # a bit error: bad CRC
    m.receive(b"\x09\x01\x02\x00")  # stuffing error
    m.receive(encode(Stop(), 5))  # seqs 2, 3 and 4 were lost on the way
    (stats,) = m.receive(encode(GetStats(), 6))
    assert isinstance(stats, StatsV2)  # the version-2 layout
    assert (stats.boot_count, stats.rx_bad_crc, stats.rx_stuffing) == (41, 1, 1)
    # seq 1 was lost too (version 3 counts it once, as its bad CRC)
    assert (stats.rx_seq_gaps, stats.frames_rx) == (4, 3)
    assert stats.max_telemetry_hz == 196 and stats.mcu_time_us == m.time_us


def test_a_new_host_session_counts_no_lost_frames():
    m = _model()
    m.receive(encode(Hello(2), 0))
    m.receive(encode(Stop(), 57))  # 56 frames of the first host lost
    m.receive(encode(Hello(2), 0))  # a second host: its seq starts again
    m.receive(encode(Stop(), 1))
    assert m.stats().rx_seq_gaps == 56


def test_stats_counters_saturate():
    m = _handshaken()
    m.rx_seq_gaps = 70_000
    assert m.stats().rx_seq_gaps == 0xFFFF


# --- through the real serial link ----------------------------------------------------------------
@pytest.fixture
def link_path(tmp_path):
    return str(tmp_path / "mcu0")


def _applied_seq(lnk: SerialLink) -> int | None:
    latest = lnk.latest_telemetry()
    return None if latest is None else latest[0].last_command_seq


def _commands_applied(lnk: SerialLink) -> bool:
    return _applied_seq(lnk) not in (None, 0)


def test_a_new_host_session_does_not_see_the_last_hosts_command_seq(link_path):
    with PtyFirmwareServer(FirmwareConfig(), seed=2, link_path=link_path):
        with SerialLink(link_path) as first:
            for _ in range(5):
                first.set_wheel_speeds(1.0, 1.0)
            assert eventually(lambda: _commands_applied(first))
        with SerialLink(link_path) as second:
            assert second.wait_telemetry(2.0) is not None
            assert second.latest_telemetry()[0].last_command_seq == 0
            seq = second.set_wheel_speeds(1.0, 1.0)
            assert 1 <= seq < 10  # the host's seq restarts with each session
            assert eventually(lambda: _applied_seq(second) == seq)
            assert second.stats().command_rtt_last_s is not None


def test_a_version_2_host_commands_a_version_1_firmware_without_stats(link_path):
    with PtyFirmwareServer(FirmwareConfig(protocol_version=1), seed=3, link_path=link_path) as srv:
        with SerialLink(link_path, stats_interval_s=0.05) as lnk:
            assert lnk.firmware.protocol_version == 1
            seq = lnk.set_wheel_speeds(2.0, 2.0)
            assert eventually(lambda: _applied_seq(lnk) == seq)
            lnk.wait_telemetry(1.0)
            assert lnk.mcu_stats is None
        received = [type(r.message).__name__ for r in srv.received()]
        assert "GetStats" not in received
        assert srv.model.decoder.stats.rejected_total == 1  # only our version-2 HELLO


def test_the_host_keeps_the_mcus_stats_current(link_path):
    server = PtyFirmwareServer(FirmwareConfig(boot_count=9), seed=4, link_path=link_path)
    with server, SerialLink(link_path, stats_interval_s=0.05) as lnk:
        assert eventually(lambda: lnk.mcu_stats is not None)
        assert lnk.mcu_stats.boot_count == 9
        before = lnk.mcu_stats.frames_rx
        for _ in range(3):
            lnk.stop()
        assert eventually(lambda: lnk.mcu_stats.frames_rx >= before + 3)
        assert lnk.stats().mcu_stats == lnk.mcu_stats and lnk.stats().mcu_restarts == 0


def test_an_mcu_that_restarts_behind_a_live_link_is_handshaken_and_configured_again(link_path):
    server = PtyFirmwareServer(FirmwareConfig(), seed=5, link_path=link_path)
    # STATS only after each handshake here, so the FAULT alone can tell of the restart
    with server, SerialLink(link_path, stats_interval_s=60.0, backoff_max_s=0.1) as lnk:
        lnk.configure(watchdog_s=0.5, telemetry_hz=50)
        assert eventually(lambda: lnk.mcu_stats is not None and server.model.watchdog_ms == 500)
        with server.lock:  # a brown-out of the motor board: a fresh MCU, one boot later
            server.model = FirmwareModel(dataclasses.replace(server.config, boot_count=2), 5)

        def commanding_again() -> bool:
            try:
                lnk.set_wheel_speeds(1.0, 1.0)
            except FleetError:
                return False  # the link is re-handshaking
            with server.lock:
                return server.model.handshaken and server.model.left.setpoint_rad_s == 1.0

        assert eventually(commanding_again)
        assert eventually(lambda: lnk.stats().mcu_restarts == 1)
        with server.lock:
            assert (server.model.watchdog_ms, server.model.telemetry_hz) == (500, 50)
        assert any(f.code == FaultCode.HANDSHAKE_REQUIRED for f in lnk.faults())


def test_a_parked_robots_mcu_that_restarts_is_found_by_its_boot_counter(link_path):
    server = PtyFirmwareServer(FirmwareConfig(), seed=8, link_path=link_path)
    with server, SerialLink(link_path, stats_interval_s=0.05, backoff_max_s=0.1) as lnk:
        lnk.configure(watchdog_s=0.5, telemetry_hz=50)
        assert eventually(lambda: lnk.mcu_stats is not None and server.model.watchdog_ms == 500)
        with server.lock:
            server.model = FirmwareModel(dataclasses.replace(server.config, boot_count=2), 8)

        def parked_and_handshaken() -> bool:
            with contextlib.suppress(FleetError):
                lnk.stop()  # parked: STOP only, which the fresh MCU obeys without a FAULT
            with server.lock:
                return server.model.handshaken and server.model.watchdog_ms == 500

        assert eventually(parked_and_handshaken)
        assert lnk.stats().mcu_restarts == 1
        assert not any(f.code == FaultCode.HANDSHAKE_REQUIRED for f in lnk.faults())


def test_the_host_drops_frames_of_a_host_type_from_the_mcu(link_path):
    server = PtyFirmwareServer(FirmwareConfig(), seed=6, link_path=link_path)
    with server, SerialLink(link_path) as lnk:
        with server.lock:
            # an echo of the host's own frames, with the host's seqs
            server._write(encode(SetWheelSpeeds(1.0, 1.0), 200) + encode(Ping(3), 201))
        assert eventually(lambda: lnk.stats().wrong_direction == 2)
        assert lnk.faults() == []
        assert lnk.wait_telemetry(1.0) is not None
        assert lnk.stats().rx_seq_gaps == 0  # the echoes' seqs are not the MCU's


def test_a_configure_the_next_device_refuses_leaves_its_own_values_in_force(link_path):
    # version-2 firmware: it refuses with a FAULT (version 3: test_protocol_v3)
    server = PtyFirmwareServer(FirmwareConfig(protocol_version=2), seed=9, link_path=link_path)
    server.start()
    try:
        with SerialLink(link_path, backoff_max_s=0.1) as lnk:
            lnk.configure(watchdog_s=0.2, telemetry_hz=50)
            assert eventually(lambda: server.model.telemetry_hz == 50)
            server.stop()
            assert lnk.wait_state(LinkState.DISCONNECTED, 5.0)
            # the device that comes back runs at 9600 baud: at most 16 Hz of telemetry
            slow = FirmwareConfig(baudrate=9600, telemetry_hz=10, protocol_version=2)
            server = PtyFirmwareServer(slow, seed=10, link_path=link_path)
            server.start()
            assert lnk.wait_state(LinkState.CONNECTED, 5.0)
            assert eventually(lambda: lnk.faults() and lnk.firmware.telemetry_hz == 10)
            assert lnk.faults()[-1].code == FaultCode.CONFIG_OUT_OF_RANGE
            assert server.model.telemetry_hz == 10
    finally:
        server.stop()


def test_the_host_refuses_a_telemetry_rate_its_baud_rate_cannot_carry(link_path):
    server = PtyFirmwareServer(FirmwareConfig(), seed=7, link_path=link_path)
    with server, SerialLink(link_path) as lnk:
        assert lnk.telemetry_hz_max == max_telemetry_hz(defaults.SERIAL_BAUDRATE) == 196
        with pytest.raises(FleetError, match=r"1\.\.196"):
            lnk.configure(watchdog_s=0.2, telemetry_hz=200)
        lnk.configure(watchdog_s=0.2, telemetry_hz=196)
        assert lnk.firmware.telemetry_hz == 196
