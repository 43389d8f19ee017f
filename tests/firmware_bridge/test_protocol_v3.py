"""What version 3 of the serial protocol adds and settles (docs/protocol.md): negotiation
with version-2 peers, CONFIGURE_REPLY, SET_WIRING and a mis-wired robot, the limiters that
never lose a reply, the seq rules, flags and counters. On the pure firmware model first,
then through the real serial link to the simulated firmware on a pty."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hand_firmware import GOOD_REPLY, HandFirmware
from waiting import eventually

from firmware_bridge.codec import Decoded, StreamDecoder, encode
from firmware_bridge.link import LinkState, SerialLink
from firmware_bridge.messages import (
    FAULT_REPLY_BURST,
    Configure,
    ConfigureReply,
    Fault,
    FaultCode,
    GetStats,
    Hello,
    HelloReply,
    Message,
    Ping,
    SetWheelSpeeds,
    SetWiring,
    Stats,
    StatsV2,
    StatusFlag,
    Stop,
    Telemetry,
    WiringFlag,
    max_telemetry_hz,
)
from firmware_bridge.sim_firmware.config import FirmwareConfig, firmware_config_from_options
from firmware_bridge.sim_firmware.model import FirmwareModel
from firmware_bridge.sim_firmware.parameters import format_value
from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer
from fleet.errors import FleetError

_NAN_COMMAND = SetWheelSpeeds(math.nan, 0.0)
_STOPPED_TRIPPED = StatusFlag.STOPPED | StatusFlag.WATCHDOG_TRIPPED


def _model(**config: object) -> FirmwareModel:
    return FirmwareModel(dataclasses.replace(FirmwareConfig().noiseless(), **config))


def _send(model: FirmwareModel, message: Message, seq: int) -> list[Message]:
    return model.handle(Decoded(seq, message))


def _handshaken(version: int = 3, **config: object) -> FirmwareModel:
    m = _model(**config)
    m.receive(encode(Hello(version), 0))
    return m


def _of(kind: type, messages: list[Message]) -> list:
    return [m for m in messages if isinstance(m, kind)]


# --- negotiation -----------------------------------------------------------------------------
def test_a_version_3_mcu_opens_a_session_of_the_version_asked_for():
    for version in (2, 3):
        m = _model()
        (reply,) = m.receive(encode(Hello(version), 0))
        assert (reply.protocol_version, m.session_version) == (version, version)


@pytest.mark.parametrize("version", [1, 4])
def test_a_hello_of_a_version_it_does_not_speak_is_answered_with_its_highest(version):
    m = _model()
    (reply,) = m.receive(encode(Hello(version), 0))
    assert reply.protocol_version == 3 and m.session_version is None
    (fault,) = _send(m, SetWheelSpeeds(1.0, 1.0), 1)
    assert fault.code == FaultCode.HANDSHAKE_REQUIRED  # no session


def test_a_version_2_mcu_answers_hello_3_with_its_own_version_and_opens_no_session():
    m = _model(protocol_version=2)
    (reply,) = m.receive(encode(Hello(3), 0))
    assert reply.protocol_version == 2 and not m.handshaken
    assert m.decoder.stats.rejected["version"] == 1


def test_a_version_2_session_of_a_version_3_mcu_is_version_2_on_the_wire():
    m = _model()
    out = m.receive(encode(Hello(2), 0))
    out += m.receive(encode(SetWiring(0x01), 1))  # unknown in version 2
    out += m.advance_to(20_000)
    assert _of(Telemetry, out)[0].status & StatusFlag.RX_ERROR
    out += m.receive(encode(Configure(5, 50), 2))  # refused the version-2 way: a FAULT
    out += m.receive(encode(GetStats(), 3))
    assert m.decoder.stats.rejected["unknown_type"] == 1 and m.wiring == 0
    assert _of(Fault, out)[0].code == FaultCode.CONFIG_OUT_OF_RANGE
    assert isinstance(out[-1], StatsV2)
    assert not _of(ConfigureReply, out) and not [m for m in out if type(m) is Stats]
    # all of it decodes as version 2 (a 36-byte STATS would be a length error there)
    host = StreamDecoder(2)
    assert len(host.feed(b"".join(encode(msg, k) for k, msg in enumerate(out)))) == len(out)
    assert host.stats.rejected_total == 0


# --- CONFIGURE_REPLY and the limiters that never lose a reply ------------------------------
def test_configure_is_answered_with_the_values_in_force_applied_or_not():
    m = _handshaken()
    (applied,) = _send(m, Configure(300, 50), 1)
    assert applied == ConfigureReply(0, 0x04, 1, 300, 50, 0)
    (refused,) = _send(m, Configure(300, max_telemetry_hz(115_200) + 1), 2)
    assert refused == ConfigureReply(int(FaultCode.CONFIG_OUT_OF_RANGE), 0x04, 2, 300, 50, 0)
    assert m.faults_sent == 0  # not a FAULT


@pytest.mark.parametrize("version", [2, 3])
def test_after_six_bad_commands_an_out_of_range_configure_still_gets_its_answer(version):
    m = _handshaken(version)
    faults = [r for seq in range(1, 7) for r in _send(m, _NAN_COMMAND, seq)]
    assert len(faults) == FAULT_REPLY_BURST  # the shared FAULT bucket is empty now
    answer = _send(m, Configure(5, 50), 7)
    if version == 2:  # the issue: a version-2 session loses the refusal to the limiter
        assert answer == [] and m.faults_suppressed == 2
    else:
        assert [(a.result, a.related_seq) for a in answer] == [(2, 7)]


def test_replies_the_bucket_cannot_send_now_are_coalesced_to_the_newest_and_sent_later():
    m = _handshaken()
    now = [r for k in range(10) for r in _send(m, Configure(300, 20 + k), 1 + k)]
    assert [r.related_seq for r in now] == [1, 2, 3, 4, 5]
    assert m.faults_suppressed == 4  # the replies to seq 6..9, replaced by the newer
    later = m.advance_to(m.time_us + 60_000)
    (reply,) = _of(ConfigureReply, later)  # as soon as a token is back (50 ms)
    assert (reply.related_seq, reply.telemetry_hz, reply.result) == (10, 29, 0)
    assert _of(Telemetry, later)  # and telemetry goes on around it


def test_handshake_required_is_never_lost_and_has_a_bucket_of_its_own():
    m = _model()
    echo = Telemetry(0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0)  # UNEXPECTED_MESSAGE
    wrong_way = [r for seq in range(10) for r in _send(m, echo, seq)]
    assert len(wrong_way) == FAULT_REPLY_BURST  # the shared FAULT bucket is empty now
    refusals = [r for seq in range(10, 22) for r in _send(m, SetWheelSpeeds(1.0, 1.0), seq)]
    assert [f.related_seq for f in refusals] == [10, 11, 12, 13, 14]
    later = _of(Fault, m.advance_to(m.time_us + 60_000))
    assert [(f.code, f.related_seq) for f in later] == [(FaultCode.HANDSHAKE_REQUIRED, 21)]
    stats = m.stats()
    assert stats.faults_sent == 2 * FAULT_REPLY_BURST + 1
    assert stats.faults_suppressed == FAULT_REPLY_BURST + 6  # 5 shared, 6 coalesced


def test_a_new_session_is_not_sent_the_replies_still_waiting_from_before_it():
    m = _handshaken()
    for k in range(7):  # five answered, the newest waiting
        _send(m, Configure(300, 20 + k), 1 + k)
    m.receive(encode(Hello(2), 0))  # a version-2 host could not even decode it
    assert not _of(ConfigureReply, m.advance_to(m.time_us + 100_000))
    m = _model()
    for seq in range(7):  # refused before any session: five sent, the newest waiting
        _send(m, SetWheelSpeeds(1.0, 1.0), seq)
    m.receive(encode(Hello(3), 0))  # the host has its session: no stale HANDSHAKE_REQUIRED
    assert not _of(Fault, m.advance_to(m.time_us + 100_000))
    assert m.stats().faults_suppressed == 2


def test_a_configure_before_any_session_is_a_fault_as_in_version_2():
    m = _model()
    (fault,) = _send(m, Configure(300, 50), 1)
    assert isinstance(fault, Fault) and fault.code == FaultCode.HANDSHAKE_REQUIRED
    (fault,) = _send(m, SetWiring(0x01), 2)  # known before a session: refused the same way
    assert fault.code == FaultCode.HANDSHAKE_REQUIRED and m.wiring == 0


# --- SET_WIRING ------------------------------------------------------------------------------
def test_set_wiring_is_judged_like_configure_and_applied_brakes():
    m = _handshaken()
    _send(m, SetWheelSpeeds(5.0, 5.0), 1)
    m.advance_to(100_000)
    (refused,) = _send(m, SetWiring(0x20), 2)  # a reserved bit
    assert (refused.result, refused.related_type, refused.wiring) == (2, 0x07, 0)
    assert m.left.speed_rad_s > 1.0 and not m.status & StatusFlag.STOPPED  # nothing changed
    (applied,) = _send(m, SetWiring(0x11), 3)
    assert applied == ConfigureReply(0, 0x07, 3, 200, 100, 0x11)
    assert m.status & StatusFlag.STOPPED and m.left.speed_rad_s == 0.0  # braked at once
    assert m.last_command_us == 0 and m.last_command_seq == 1  # no command, watchdog unfed
    _send(m, Hello(3), 0)  # a new session: the wiring as built again
    assert m.wiring == 0


def _forward_after(m: FirmwareModel, left: float = 5.0, right: float = 5.0) -> Telemetry:
    """Command for 0.3 s from rest; the last telemetry."""
    start = m.ticks()
    for k in range(15):
        _send(m, SetWheelSpeeds(left, right), 1 + k)
        frames = _of(Telemetry, m.advance_to(m.time_us + 20_000))
    last = frames[-1]
    return dataclasses.replace(
        last, ticks_left=last.ticks_left - start[0], ticks_right=last.ticks_right - start[1]
    )


@pytest.mark.parametrize(
    ("faults", "correction"),
    [
        ({"motor_reversed": "L"}, WiringFlag.LEFT_MOTOR_REVERSED),
        ({"encoder_reversed": "R"}, WiringFlag.RIGHT_ENCODER_REVERSED),
        (
            {"motor_reversed": "LR", "encoder_reversed": "L"},
            WiringFlag.LEFT_MOTOR_REVERSED
            | WiringFlag.RIGHT_MOTOR_REVERSED
            | WiringFlag.LEFT_ENCODER_REVERSED,
        ),
        (
            {"swapped": True, "motor_reversed": "L"},
            WiringFlag.SWAPPED | WiringFlag.RIGHT_MOTOR_REVERSED,
        ),
    ],
    ids=["left-motor", "right-encoder", "both-motors-left-encoder", "swapped-channel-L-motor"],
)
def test_a_mis_wired_robot_drives_right_once_the_host_corrects_its_wiring(faults, correction):
    config = firmware_config_from_options({k: format_value(v) for k, v in faults.items()})
    assert config.wiring_correction == correction
    wrong = _handshaken(**faults)
    moved = _forward_after(wrong, 5.0, 3.0)
    assert not (moved.ticks_left > 0 and moved.ticks_right > 0 and wrong.pose.x_m > 0.0)
    right = _handshaken(**faults)
    (reply,) = _send(right, SetWiring(int(correction)), 1)
    assert reply.applied and reply.wiring == correction
    moved = _forward_after(right, 5.0, 3.0)
    per_rad = right.config.counts_per_rev / math.tau
    # ticks rise forward on both wheels, at their setpoints' ratio; the robot turns right
    assert moved.ticks_left > 0 and moved.ticks_right > 0 and right.pose.x_m > 0.02
    assert moved.ticks_left / moved.ticks_right == pytest.approx(5.0 / 3.0, rel=0.1)
    assert right.pose.theta_rad < 0.0 and right.left.speed_rad_s == pytest.approx(5.0, rel=0.05)
    assert moved.ticks_left / per_rad > 1.0  # the wheel turned more than a radian


def test_an_uncorrected_reversed_motor_runs_its_loop_away():
    m = _handshaken(motor_reversed="L")
    moved = _forward_after(m)
    assert moved.ticks_left < 0 < moved.ticks_right  # the left wheel, full speed backwards
    assert m.left.setpoint_rad_s == -m.config.max_wheel_speed_rad_s
    assert m.left.speed_rad_s < -0.5 * m.config.max_wheel_speed_rad_s


# --- seq rules -------------------------------------------------------------------------------
def _stats_after(m: FirmwareModel, *frames: bytes) -> Stats:
    for frame in frames:
        m.receive(frame)
    stats = m.stats()
    return stats


def _corrupted(message: Message, seq: int) -> bytes:
    frame = bytearray(encode(message, seq))
    frame[-3] ^= 0x01  # a CRC byte
    return bytes(frame)


def test_a_corrupted_frame_counts_once_as_its_rejection_not_also_as_a_gap():
    stats = _stats_after(_handshaken(), encode(Stop(), 1), _corrupted(Stop(), 2), encode(Stop(), 3))
    assert (stats.rx_bad_crc, stats.rx_seq_gaps) == (1, 0)
    stats = _stats_after(_handshaken(), encode(Stop(), 1), encode(Stop(), 5))  # 2..4 lost
    assert stats.rx_seq_gaps == 3


def test_a_repeated_frame_is_a_duplicate_acted_on_and_the_order_unchanged():
    m = _handshaken()
    stats = _stats_after(m, encode(Stop(), 1), encode(SetWheelSpeeds(2.0, 2.0), 2))
    assert (stats.rx_duplicates, m.left.setpoint_rad_s) == (0, 2.0)
    stats = _stats_after(m, encode(Stop(), 1))  # a retransmitted STOP: it still stops
    assert (stats.rx_duplicates, stats.rx_seq_gaps, m.left.setpoint_rad_s) == (1, 0, 0.0)
    stats = _stats_after(m, encode(Stop(), 3))  # in order after the repeat
    assert (stats.rx_duplicates, stats.rx_seq_gaps) == (1, 0)


def test_a_hello_of_another_version_is_a_rejection_and_no_gap():
    m = _handshaken()
    stats = _stats_after(m, encode(Stop(), 1), encode(Hello(1), 2), encode(Stop(), 3))
    assert (stats.rx_version, stats.rx_seq_gaps) == (1, 0)


def test_nothing_is_counted_lost_before_a_session_and_each_hello_restarts_the_order():
    m = _model()
    stats = _stats_after(m, encode(Ping(1), 40), encode(Ping(2), 90), encode(Hello(3), 0))
    assert (stats.rx_seq_gaps, stats.rx_duplicates) == (0, 0)
    stats = _stats_after(m, encode(Hello(3), 0), encode(Hello(3), 0), encode(Stop(), 1))
    assert (stats.rx_seq_gaps, stats.rx_duplicates, m.last_command_seq) == (0, 0, 1)


def test_a_stop_before_any_session_leaves_last_command_seq_zero():
    m = _model()
    _send(m, Stop(), 7)
    assert m.last_command_seq == 0 and m.status & StatusFlag.STOPPED


# --- flags and counters ----------------------------------------------------------------------
def test_a_watchdog_trip_sets_stopped_too_and_stop_or_a_command_clears_it():
    m = _handshaken()
    _send(m, SetWheelSpeeds(5.0, 5.0), 1)
    assert not m.status & _STOPPED_TRIPPED
    m.advance_to(m.time_us + 250_000)
    assert m.status & _STOPPED_TRIPPED == _STOPPED_TRIPPED
    _send(m, Stop(), 2)
    assert m.status & _STOPPED_TRIPPED == StatusFlag.STOPPED  # the host is back
    _send(m, SetWheelSpeeds(1.0, 1.0), 3)
    assert not m.status & _STOPPED_TRIPPED
    m.set_motor_fault(True)
    assert m.status & StatusFlag.STOPPED  # a driver fault's brake too


def test_a_version_2_mcu_keeps_its_flags():
    m = _handshaken(2, protocol_version=2)
    _send(m, SetWheelSpeeds(5.0, 5.0), 1)
    m.advance_to(m.time_us + 250_000)
    assert m.status & _STOPPED_TRIPPED == StatusFlag.WATCHDOG_TRIPPED


def test_watchdog_trips_count_every_expiry_parked_or_not_but_none_while_stop_is_sent():
    m = _handshaken()
    m.advance_to(250_000)
    assert m.stats().watchdog_trips == 1  # boot's own expiry
    _send(m, Stop(), 1)  # parked, then silent: it expires again
    m.advance_to(m.time_us + 250_000)
    assert m.stats().watchdog_trips == 2
    for k in range(20):  # parked, as this host parks: STOP in every tick
        _send(m, Stop(), 2 + k)
        m.advance_to(m.time_us + 50_000)
    assert m.stats().watchdog_trips == 2


def test_frames_rx_counts_the_get_stats_being_answered():
    m = _model()
    (stats,) = m.receive(encode(GetStats(), 0))
    assert stats.frames_rx == 1
    m.receive(_corrupted(Stop(), 1))
    (stats,) = m.receive(encode(GetStats(), 2))
    assert stats.frames_rx == 2 and len(encode(stats, 0)) == 36 + 6  # version-3 layout


def test_a_default_telemetry_rate_the_link_cannot_carry_is_clamped_at_boot():
    m = FirmwareModel(FirmwareConfig(telemetry_hz=500))
    assert m.hello_reply().telemetry_hz == max_telemetry_hz(115_200) == 196
    assert m.telemetry_period_us == round(1e6 / 196)
    assert FirmwareModel(FirmwareConfig(telemetry_hz=500, baudrate=921_600)).telemetry_hz == 500


def test_an_empty_firmware_name_is_eight_nul_bytes_and_valid():
    reply = FirmwareModel(FirmwareConfig(firmware_name="")).hello_reply()
    assert HelloReply.STRUCT.pack(*reply.wire_fields())[3:11] == b"\x00" * 8
    (decoded,) = StreamDecoder().feed(encode(reply, 0))
    assert decoded.message.firmware_name == ""


def test_wiring_fault_options_parse_and_are_checked():
    config = firmware_config_from_options(
        {"motor_reversed": "LR", "encoder_reversed": "R", "swapped": "true"}
    )
    assert (config.motor_reversed, config.encoder_reversed, config.swapped) == ("LR", "R", True)
    with pytest.raises(FleetError, match=r"motor_reversed='X': must be one of none, L, R, LR"):
        firmware_config_from_options({"motor_reversed": "X"})
    with pytest.raises(FleetError, match=r"swapped='yes': not true or false"):
        firmware_config_from_options({"swapped": "yes"})


# --- through the real serial link ------------------------------------------------------------
@pytest.fixture
def link_path(tmp_path):
    return str(tmp_path / "mcu0")


def _kinds(server: PtyFirmwareServer) -> list[str]:
    return [type(r.message).__name__ for r in server.received()]


def test_a_version_3_host_falls_back_to_a_version_2_session(link_path):
    server = PtyFirmwareServer(FirmwareConfig(protocol_version=2), seed=1, link_path=link_path)
    with server, SerialLink(link_path, stats_interval_s=0.05) as lnk:
        assert lnk.firmware.protocol_version == lnk.session_version == 2
        assert eventually(lambda: isinstance(lnk.mcu_stats, StatsV2))  # the 34-byte layout
        seq = lnk.set_wheel_speeds(1.0, 1.0)
        assert eventually(lambda: server.model.left.setpoint_rad_s == 1.0)
        # the HELLO 3 was a version rejection, answered; then HELLO 2, of seq 0 again
        assert server.model.decoder.stats.rejected["version"] >= 1
        assert (server.received()[0].seq, server.received()[0].message) == (0, Hello(2))
        assert "SetWiring" not in _kinds(server) and seq >= 1
        assert lnk.stats().rejected == dict.fromkeys(lnk.stats().rejected, 0)


def test_a_version_3_host_refuses_wiring_corrections_a_version_2_mcu_cannot_make(link_path):
    server = PtyFirmwareServer(FirmwareConfig(protocol_version=2), seed=1, link_path=link_path)
    with server:
        lnk = SerialLink(link_path, wiring=int(WiringFlag.LEFT_MOTOR_REVERSED))
        with pytest.raises(
            FleetError, match=r"LEFT_MOTOR_REVERSED.*speaks serial protocol version 2"
        ):
            lnk.open()
        assert lnk.state is LinkState.CLOSED
        assert server.model.decoder.stats.rejected["version"] >= 1  # its HELLO 3s
        assert _kinds(server) == [] and not server.model.handshaken  # and no HELLO 2


def test_a_version_2_host_gets_a_version_2_session_with_nothing_of_version_3(link_path):
    server = PtyFirmwareServer(FirmwareConfig(), seed=2, link_path=link_path)
    with server, SerialLink(link_path, protocol_version=2, stats_interval_s=0.05) as lnk:
        assert lnk.firmware.protocol_version == 2 and server.model.session_version == 2
        assert eventually(lambda: isinstance(lnk.mcu_stats, StatsV2))
        lnk.configure(watchdog_s=0.3, telemetry_hz=50)
        assert lnk.wait_telemetry(1.0) is not None
        assert lnk.stats().rejected == dict.fromkeys(lnk.stats().rejected, 0)
        assert lnk.configure_replies() == []


def test_the_host_corrects_a_mis_wired_robot_after_every_handshake(link_path):
    config = FirmwareConfig(motor_reversed="L", encoder_reversed="R", swapped=True)
    flags = config.wiring_correction
    server = PtyFirmwareServer(config, seed=3, link_path=link_path)
    with server, SerialLink(link_path, wiring=flags) as lnk:
        assert lnk.wiring_in_force == flags and server.model.wiring == flags
        first = lnk.wait_telemetry(1.0)

        def driven_5_cm() -> bool:
            lnk.set_wheel_speeds(5.0, 5.0)
            lnk.wait_telemetry(1.0)
            return server.true_pose()[0] > 0.05

        assert eventually(driven_5_cm)
        last = lnk.latest_telemetry()[0]
        assert last.ticks_left - first.ticks_left > 50 and last.ticks_right - first.ticks_right > 50
        lnk.configure(watchdog_s=0.3, telemetry_hz=50)
        with server.lock:  # a new host session (as after a reconnection): the wiring as built
            server.model.receive(encode(Hello(3), 0))
        assert server.model.wiring == 0
        lnk._lost("test: reconnect")
        assert lnk.wait_state(LinkState.CONNECTED, 5.0)
        lnk.ping(timeout_s=2.0)
        kinds = _kinds(server)
        last_hello = len(kinds) - 1 - kinds[::-1].index("Hello")
        assert kinds[last_hello : last_hello + 4] == ["Hello", "SetWiring", "GetStats", "Configure"]
        assert server.model.wiring == flags


def test_a_refused_set_wiring_is_a_clear_error_naming_the_flags(link_path):
    server = PtyFirmwareServer(FirmwareConfig(), seed=4, link_path=link_path)
    with server:
        model = server.model
        model._set_wiring = lambda msg, decoded: model._configure_reply(False, decoded)
        lnk = SerialLink(link_path, wiring=int(WiringFlag.SWAPPED))
        with pytest.raises(FleetError, match=r"refused the wiring corrections SWAPPED"):
            lnk.open()
        assert lnk.state is LinkState.CLOSED
    with pytest.raises(FleetError, match="reserved"):
        SerialLink(link_path, wiring=0x20)


def test_set_wiring_on_a_live_link_is_confirmed(link_path):
    server = PtyFirmwareServer(FirmwareConfig(motor_reversed="R"), seed=5, link_path=link_path)
    with server, SerialLink(link_path) as lnk:
        reply = lnk.set_wiring(int(WiringFlag.RIGHT_MOTOR_REVERSED))
        assert reply.applied and lnk.wiring_in_force == server.model.wiring == 0x02


def test_configure_is_confirmed_and_a_refusal_leaves_the_values_in_force(link_path):
    server = PtyFirmwareServer(FirmwareConfig(), seed=6, link_path=link_path)
    server.start()
    try:
        with SerialLink(link_path, backoff_max_s=0.1) as lnk:
            reply = lnk.configure(watchdog_s=0.3, telemetry_hz=50, timeout_s=1.0)
            assert reply.applied and (reply.watchdog_ms, reply.telemetry_hz) == (300, 50)
            server.stop()
            assert lnk.wait_state(LinkState.DISCONNECTED, 5.0)
            # the device that comes back runs at 9600 baud: at most 16 Hz of telemetry
            server = PtyFirmwareServer(FirmwareConfig(baudrate=9600, telemetry_hz=10), seed=7,
                                       link_path=link_path)  # fmt: skip
            server.start()
            assert lnk.wait_state(LinkState.CONNECTED, 5.0)
            assert eventually(lambda: lnk.stats().configure_refused == 1)
            assert (lnk.firmware.watchdog_ms, lnk.firmware.telemetry_hz) == (200, 10)
            assert lnk.faults() == []  # a CONFIGURE_REPLY, not a FAULT
    finally:
        server.stop()


def test_the_host_caps_a_firmware_rate_its_baud_rate_cannot_carry():
    fw = HandFirmware(reply=dataclasses.replace(GOOD_REPLY, telemetry_hz=500), keep_reading=True)
    try:
        with SerialLink(fw.path, handshake_timeout_s=2.0) as lnk:
            assert lnk.firmware.telemetry_hz == 196 and lnk.stats().telemetry_capped == 1
            assert eventually(lambda: Configure(200, 196) in [d.message for d in fw.received()])
    finally:
        fw.close()


def test_an_empty_firmware_name_is_accepted_and_shown_as_empty():
    fw = HandFirmware(reply=dataclasses.replace(GOOD_REPLY, firmware_name=""))
    try:
        with SerialLink(fw.path, handshake_timeout_s=2.0) as lnk:
            assert lnk.firmware.firmware_name == ""
    finally:
        fw.close()


def test_the_host_counts_repeated_and_corrupted_mcu_frames_as_the_mcu_does():
    fw = HandFirmware()
    try:
        with SerialLink(fw.path, handshake_timeout_s=2.0) as lnk:
            t = Telemetry(10_000, 1, 2, 0, 0, 0, 0, 0, 9.8, 0, 0)
            fw.write(encode(t, 1) + encode(t, 1) + _corrupted(t, 2) + encode(t, 3))
            assert eventually(lambda: lnk.telemetry_count == 3)
            stats = lnk.stats()
            assert (stats.rx_duplicates, stats.rx_seq_gaps, stats.rejected["bad_crc"]) == (1, 0, 1)
    finally:
        fw.close()


def test_a_loopback_controller_falls_back_to_a_version_2_firmware():
    from firmware_bridge.motor import open_motor_controller

    motor = open_motor_controller("loopback://protocol_version=2")
    assert isinstance(motor.open(), HelloReply) and motor.firmware.protocol_version == 2
    assert isinstance(motor.mcu_stats, StatsV2)
    motor.set_wheel_speeds(1.0, 1.0)
    assert motor.model.left.setpoint_rad_s == 1.0  # a session: not HANDSHAKE_REQUIRED
    motor.close()
