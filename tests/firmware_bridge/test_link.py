"""The serial link against the simulated firmware over a real pty (and TCP) and real pyserial."""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator

import pytest
import serial
from hand_firmware import HandFirmware
from waiting import eventually

from firmware_bridge.codec import StreamDecoder, encode
from firmware_bridge.link import LinkDownError, LinkState, SerialLink
from firmware_bridge.messages import Configure, SetWheelSpeeds, StatusFlag, Stop, Telemetry
from firmware_bridge.sim_firmware.config import FirmwareConfig
from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer
from firmware_bridge.sim_firmware.tcp_server import TcpFirmwareServer
from fleet.errors import FleetError


def _applied_seq(lnk: SerialLink) -> int | None:
    latest = lnk.latest_telemetry()
    return None if latest is None else latest[0].last_command_seq


@pytest.fixture
def link_path(tmp_path):
    return str(tmp_path / "mcu0")


@pytest.fixture
def server(link_path):
    srv = PtyFirmwareServer(FirmwareConfig(), seed=1, link_path=link_path)
    srv.start()
    yield srv
    srv.stop()


class Collector:
    def __init__(self) -> None:
        self.frames: list[Telemetry] = []
        self.lock = threading.Lock()

    def __call__(self, telemetry: Telemetry, host_time_s: float) -> None:
        with self.lock:
            self.frames.append(telemetry)

    def snapshot(self) -> list[Telemetry]:
        with self.lock:
            return list(self.frames)


@pytest.fixture
def collector():
    return Collector()


@pytest.fixture
def link(server, link_path, collector):
    lnk = SerialLink(link_path, on_telemetry=collector, backoff_max_s=0.2)
    lnk.open()
    yield lnk
    lnk.close()


def test_handshake_reports_firmware_identity_and_limits(server, link):
    fw = link.firmware
    assert fw is not None
    assert (fw.protocol_version, fw.firmware_name, fw.counts_per_rev) == (3, "fleetsim", 1440)
    assert fw.watchdog_ms == 200 and fw.telemetry_hz == 100
    assert fw.max_wheel_speed_rad_s == pytest.approx(20.0)
    assert link.state is LinkState.CONNECTED
    assert any(type(r.message).__name__ == "Hello" for r in server.received())
    assert link.wait_telemetry(2.0) is not None


def test_speed_command_turns_into_wheel_motion_and_ticks(server, link):
    first = link.wait_telemetry(2.0)
    assert first is not None

    def driven_5_cm() -> bool:
        link.set_wheel_speeds(5.0, 5.0)  # once a frame: the watchdog stays fed
        link.wait_telemetry(1.0)
        return server.true_pose()[0] > 0.05

    assert eventually(driven_5_cm)
    seq = link.set_wheel_speeds(5.0, 5.0)
    assert eventually(lambda: _applied_seq(link) == seq)
    last = link.latest_telemetry()[0]
    assert last.ticks_left - first.ticks_left > 50
    assert last.ticks_right - first.ticks_right > 50
    assert not last.status & StatusFlag.WATCHDOG_TRIPPED
    received = [r for r in server.received() if isinstance(r.message, SetWheelSpeeds)]
    assert received[-1].seq == seq and received[-1].message == SetWheelSpeeds(5.0, 5.0)
    assert server.true_pose()[0] > 0.05
    stats = link.stats()
    assert stats.command_rtt_last_s is not None and stats.command_rtt_last_s > 0
    assert stats.frames_rx > 10 and stats.rx_frames_per_s > 0
    assert stats.rejected["bad_crc"] == 0


def test_watchdog_stops_wheels_within_timeout_plus_one_period(server, link, collector):
    for _ in range(3):  # feed the watchdog a few times, each once the last was applied
        seq = link.set_wheel_speeds(8.0, -8.0)
        assert eventually(lambda seq=seq: _applied_seq(link) == seq)

    def tripped_for_a_while() -> bool:
        frames = collector.snapshot()
        return len(frames) > 3 and all(t.status & StatusFlag.WATCHDOG_TRIPPED for t in frames[-3:])

    assert eventually(tripped_for_a_while)
    frames = collector.snapshot()
    last_cmd_us = max(
        r.mcu_time_us for r in server.received() if isinstance(r.message, SetWheelSpeeds)
    )
    period_us = 10_000
    tripped = [t for t in frames if t.status & StatusFlag.WATCHDOG_TRIPPED]
    moving_then = [t for t in frames if last_cmd_us < t.mcu_time_us < last_cmd_us + 200_000]
    assert tripped, "the watchdog never tripped"
    first_trip = next(t for t in frames if t.mcu_time_us > last_cmd_us and t in tripped)
    assert first_trip.mcu_time_us <= last_cmd_us + 200_000 + period_us
    # Still commanded before the timeout: not tripped and the wheels were turning.
    assert moving_then and not any(t.status & StatusFlag.WATCHDOG_TRIPPED for t in moving_then)
    after = [t for t in frames if t.mcu_time_us >= first_trip.mcu_time_us]
    assert len(after) >= 3
    assert len({(t.ticks_left, t.ticks_right) for t in after}) == 1  # wheels stand still


def test_stop_brakes_and_sets_the_flag(server, link):
    moving = link.set_wheel_speeds(5.0, 5.0)
    assert eventually(lambda: _applied_seq(link) == moving)
    seq = link.stop()
    assert eventually(lambda: _applied_seq(link) == seq)
    telemetry = link.latest_telemetry()[0]
    assert telemetry.status & StatusFlag.STOPPED
    assert server.received()[-1].message == Stop()


def test_non_finite_command_is_refused_and_never_reaches_the_wire(server, link):
    with pytest.raises(FleetError, match="non-finite"):
        link.set_wheel_speeds(math.nan, 1.0)
    with pytest.raises(FleetError, match="non-finite"):
        link.set_wheel_speeds(0.0, math.inf)
    link.set_wheel_speeds(1000.0, -1000.0)  # beyond the firmware's limit: clamped
    link.ping(timeout_s=5.0)  # the firmware has handled everything sent before
    speeds = [r.message for r in server.received() if isinstance(r.message, SetWheelSpeeds)]
    assert speeds == [SetWheelSpeeds(20.0, -20.0)]
    stats = link.stats()
    assert stats.commands_refused == 2 and stats.commands_clamped == 1


def test_ping_round_trip(link):
    rtt_s = link.ping(timeout_s=2.0)
    assert 0 < rtt_s < 2.0


def test_closed_device_is_reported_and_link_recovers_on_a_new_one(server, link, link_path):
    states: list[LinkState] = []
    link.on_state_change = states.append
    assert link.wait_telemetry(2.0) is not None
    server.stop()
    assert link.wait_state(LinkState.DISCONNECTED, 2.0)
    assert link.stats().disconnects == 1
    with pytest.raises(LinkDownError):
        link.set_wheel_speeds(1.0, 1.0)
    replacement = PtyFirmwareServer(FirmwareConfig(), seed=2, link_path=link_path)
    replacement.start()
    try:
        assert link.wait_state(LinkState.CONNECTED, 10.0)
        assert link.stats().reconnects == 1
        assert states[:2] == [LinkState.DISCONNECTED, LinkState.CONNECTED]
        seq = link.set_wheel_speeds(2.0, 2.0)
        link.ping(timeout_s=5.0)
        got = [r for r in replacement.received() if isinstance(r.message, SetWheelSpeeds)]
        assert [(r.seq, r.message) for r in got] == [(seq, SetWheelSpeeds(2.0, 2.0))]
        assert any(type(r.message).__name__ == "Hello" for r in replacement.received())
    finally:
        link.close()
        replacement.stop()


def test_protocol_version_mismatch_is_refused_with_a_clear_error(link_path):
    with PtyFirmwareServer(FirmwareConfig(protocol_version=4), link_path=link_path):
        lnk = SerialLink(link_path, handshake_timeout_s=2.0)
        with pytest.raises(FleetError, match=r"speaks serial protocol version 4.*version 1, 2, 3"):
            lnk.open()
        assert lnk.state is LinkState.CLOSED


def test_silent_device_and_missing_device_give_clear_errors(tmp_path):
    master, slave = os.openpty()
    try:
        lnk = SerialLink(os.ttyname(slave), handshake_timeout_s=0.3)
        with pytest.raises(FleetError, match=r"no handshake reply within 0\.3 s"):
            lnk.open()
    finally:
        os.close(master)
        os.close(slave)
    with pytest.raises(FleetError, match="cannot open serial device"):
        SerialLink(str(tmp_path / "nothing-here")).open()


def test_corrupted_frames_to_the_firmware_are_counted_and_flagged(server, link_path):
    port = serial.serial_for_url(link_path, timeout=0.05)
    try:
        port.write(b"\x05\x01\x02\x03\x04\x00" + encode(SetWheelSpeeds(1.0, 1.0), 9))
        decoder = StreamDecoder()
        flagged = []

        def rx_error_reported() -> bool:
            for d in decoder.feed(port.read(port.in_waiting or 1)):
                if isinstance(d.message, Telemetry) and d.message.status & StatusFlag.RX_ERROR:
                    flagged.append(d.message)
            return bool(flagged)

        assert eventually(rx_error_reported)
    finally:
        port.close()
    assert server.model.decoder.stats.rejected["bad_crc"] == 1
    assert [r.message for r in server.received()] == [SetWheelSpeeds(1.0, 1.0)]


@contextlib.contextmanager
def firmware_sim_process(
    *options: str, sigint_ignored: bool = False
) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """The real `fleet firmware-sim` command in its own process, and the address it prints.
    `sigint_ignored`: started as a shell starts a background job, SIGINT ignored."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if sigint_ignored else None
    try:  # an ignored signal stays ignored across exec: the child starts with it so
        proc = subprocess.Popen(
            [sys.executable, "-m", "fleet.cli", "firmware-sim", *options],
            stdout=subprocess.PIPE,
            text=True,
        )
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    try:
        assert proc.stdout is not None
        yield proc, proc.stdout.readline().strip()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


@pytest.mark.parametrize(
    ("stop_signal", "sigint_ignored"),
    [(signal.SIGINT, False), (signal.SIGTERM, False), (signal.SIGINT, True)],
    ids=["ctrl-c", "term", "ctrl-c-started-in-the-background"],
)
def test_firmware_sim_command_runs_in_its_own_process(link_path, stop_signal, sigint_ignored):
    with firmware_sim_process(
        "--link", link_path, "--seed", "3", sigint_ignored=sigint_ignored
    ) as (proc, address):
        link, arrow, device = address.partition(" -> ")  # the link, and the device behind it
        assert link == link_path and arrow and device == os.readlink(link_path)
        assert device.startswith("/dev/pts/")
        with SerialLink(link_path, handshake_timeout_s=5.0) as lnk:
            assert lnk.firmware is not None and lnk.firmware.firmware_name == "fleetsim"
            assert lnk.wait_telemetry(2.0) is not None
        proc.send_signal(stop_signal)
        assert proc.wait(timeout=10) == 0
        assert not os.path.lexists(link_path)  # the stable name goes with the device


def test_link_counts_rejections_by_kind_and_sequence_gaps():
    fw = HandFirmware()
    try:
        with SerialLink(fw.path, handshake_timeout_s=2.0) as lnk:
            assert lnk.firmware is not None and lnk.firmware.counts_per_rev == 2048
            t = Telemetry(10_000, 1, 2, 0, 0, 0, 0, 0, 9.8, 0, 0)
            bad_crc = bytearray(encode(t, 3))
            bad_crc[3] ^= 0x40  # a data byte (byte 0 and 5 are COBS codes)
            fw.write(
                encode(t, 1)
                + encode(t, 2)
                + bytes(bad_crc)  # seq 3 lost to a bit error
                + b"\x01\x02\x03\x00"  # too short to be a frame
                + encode(t, 6)  # seq 4 and 5 never sent
                + b"\x7f" * 100  # line noise without a delimiter: oversize
                + b"\x00"
                + encode(t, 7)
            )
            assert eventually(lambda: lnk.telemetry_count >= 4)
            stats = lnk.stats()
            assert lnk.telemetry_count == 4
            # seq 3 (its bad CRC) and 4, 5 (never sent) are missing before seq 6, but two
            # frames were rejected in between: counted once, as rejections (protocol §4)
            assert stats.rx_seq_gaps == 1
            assert stats.rejected["bad_crc"] == 1
            assert stats.rejected["bad_length"] == 1
            assert stats.rejected["oversize"] == 1
            assert stats.frames_rx == 5  # the HELLO_REPLY and four telemetry frames
    finally:
        fw.close()


def test_configure_changes_the_telemetry_rate_in_mcu_time(server, link, collector):
    link.configure(watchdog_s=0.5, telemetry_hz=50)
    # The PONG comes after the firmware applied CONFIGURE: every later frame is at 50 Hz.
    link.ping(timeout_s=5.0)
    start = len(collector.snapshot())
    assert eventually(lambda: len(collector.snapshot()) >= start + 6)
    later = collector.snapshot()[start:]
    steps_us = {b.mcu_time_us - a.mcu_time_us for a, b in itertools.pairwise(later)}
    assert steps_us == {20_000}
    with server.lock:
        assert server.model.hello_reply().watchdog_ms == 500
    # The link's view of the firmware follows what it configured.
    assert link.firmware is not None
    assert (link.firmware.watchdog_ms, link.firmware.telemetry_hz) == (500, 50)
    with pytest.raises(FleetError, match="telemetry_hz"):
        link.configure(watchdog_s=0.2, telemetry_hz=5000)


def test_a_failing_callback_does_not_stop_the_reader(server, link_path, caplog):
    calls = []

    def broken(telemetry, host_time_s):
        calls.append(telemetry)
        raise RuntimeError("user bug")

    with SerialLink(link_path, on_telemetry=broken) as lnk:
        first = lnk.telemetry_count
        assert lnk.wait_telemetry(2.0, after=first + 3) is not None
        assert lnk.stats().callback_errors >= 3 and len(calls) >= 3
        assert lnk.state is LinkState.CONNECTED
    assert "user bug" in caplog.text


def test_link_over_tcp_commands_disconnects_and_recovers():
    first = TcpFirmwareServer(FirmwareConfig(), seed=4)
    first.start()
    url = first.address
    lnk = SerialLink(url, backoff_max_s=0.2)
    try:
        lnk.open()
        assert url.startswith("socket://127.0.0.1:")
        assert lnk.firmware is not None and lnk.firmware.counts_per_rev == 1440
        seq = lnk.set_wheel_speeds(4.0, 4.0)
        assert eventually(lambda: _applied_seq(lnk) == seq)
        assert [r.message for r in first.received() if isinstance(r.message, SetWheelSpeeds)] == [
            SetWheelSpeeds(4.0, 4.0)
        ]
        first.stop()
        assert lnk.wait_state(LinkState.DISCONNECTED, 5.0)
        second = TcpFirmwareServer(FirmwareConfig(), seed=5, port=first.port)
        second.start()
        try:
            assert lnk.wait_state(LinkState.CONNECTED, 10.0)
            assert lnk.stats().reconnects == 1
            assert lnk.wait_telemetry(2.0) is not None
        finally:
            lnk.close()
            second.stop()
    finally:
        lnk.close()
        first.stop()


def test_firmware_sim_over_tcp_in_its_own_process():
    with firmware_sim_process("--tcp", "127.0.0.1:0") as (proc, url):
        assert url.startswith("socket://127.0.0.1:")
        with SerialLink(url, handshake_timeout_s=5.0) as lnk:
            assert lnk.wait_telemetry(2.0) is not None
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0


def test_firmware_sim_reports_a_bad_link_path_as_one_clear_error(tmp_path, capsys):
    from fleet.cli import main

    assert main(["firmware-sim", "--link", str(tmp_path / "no" / "such" / "dir")]) == 2
    assert "cannot set up the simulated device" in capsys.readouterr().err
    assert main(["firmware-sim", "--telemetry-hz", "0"]) == 2
    assert "telemetry_hz" in capsys.readouterr().err


def test_ekf_over_the_real_link_tracks_the_true_pose(server, link, collector):
    from robot_agent.estimator import TelemetryEstimator
    from robot_agent.odometry import WheelGeometry

    fw = link.firmware
    assert fw is not None
    estimator = TelemetryEstimator(WheelGeometry(counts_per_rev=fw.counts_per_rev))
    # Stand still (watchdog tripped) long enough to learn the gyro bias, then drive an arc.
    assert eventually(lambda: len(collector.snapshot()) >= 100)
    start = link.telemetry_count
    while link.telemetry_count < start + 100:  # 1 s of MCU time, commanded at every frame
        link.set_wheel_speeds(4.0, 6.0)
        assert link.wait_telemetry(1.0) is not None
    link.stop()
    frames = collector.snapshot()
    for telemetry in frames:
        estimator.update(telemetry)
    truth = server.true_pose_at(frames[-1].mcu_time_us)
    assert truth is not None and math.hypot(truth[0], truth[1]) > 0.1  # it really moved
    x, y, theta = estimator.pose
    assert math.hypot(x - truth[0], y - truth[1]) < 0.01
    assert abs(math.remainder(theta - truth[2], math.tau)) < 0.01
    # No frame may be lost by the firmware, the codec or the link. The only loss allowed
    # is the pty itself refusing bytes while the host was stalled (a loaded machine),
    # which the server counts; the test asserts every gap is explained by that.
    lost = estimator.odometry.dropped_frames + link.stats().rx_seq_gaps
    assert lost == 0 or server.tx_dropped_bytes > 0


def test_configure_is_re_sent_after_a_reconnect(server, link, link_path):
    link.configure(watchdog_s=0.5, telemetry_hz=50)
    server.stop()
    assert link.wait_state(LinkState.DISCONNECTED, 2.0)
    replacement = PtyFirmwareServer(FirmwareConfig(), seed=2, link_path=link_path)
    replacement.start()
    try:
        assert link.wait_state(LinkState.CONNECTED, 10.0)
        link.ping(timeout_s=5.0)  # everything sent before has been handled
        kinds = [type(r.message).__name__ for r in replacement.received()]
        assert "Configure" in kinds and kinds.index("Hello") < kinds.index("Configure")
        assert Configure(500, 50) in [r.message for r in replacement.received()]
        with replacement.lock:
            assert replacement.model.hello_reply().telemetry_hz == 50
        assert link.firmware is not None and link.firmware.telemetry_hz == 50
    finally:
        link.close()
        replacement.stop()


def test_reopen_backoff_doubles_up_to_its_maximum_and_resets_on_success(link_path):
    first = PtyFirmwareServer(FirmwareConfig(), seed=1, link_path=link_path)
    first.start()
    lnk = SerialLink(link_path, backoff_min_s=0.01, backoff_max_s=0.04)
    try:
        lnk.open()
        first.stop()  # the device and its stable name go away
        assert lnk.wait_state(LinkState.DISCONNECTED, 2.0)
        seen: set[float] = set()

        def tried_a_while() -> bool:
            stats = lnk.stats()
            seen.add(stats.reopen_backoff_s)
            return stats.reopen_attempts >= 6

        assert eventually(tried_a_while)
        assert seen <= {0.01, 0.02, 0.04} and 0.04 in seen
        assert lnk.stats().reopen_backoff_s == 0.04  # capped
        assert "cannot open serial device" in (lnk.stats().last_error or "")
        second = PtyFirmwareServer(FirmwareConfig(), seed=2, link_path=link_path)
        second.start()
        try:
            assert lnk.wait_state(LinkState.CONNECTED, 5.0)
            assert lnk.stats().reopen_backoff_s == 0.01
        finally:
            lnk.close()
            second.stop()
    finally:
        lnk.close()
        first.stop()


def test_agent_wiring_rebaselines_odometry_when_the_link_reconnects(link_path):
    """The wiring docs/firmware-bridge.md shows: state changes go through the same queue as
    telemetry, and CONNECTED re-baselines the estimator. The second MCU restarted with a
    clock reading later than the first's and its tick counters back at zero."""
    import queue

    from robot_agent.estimator import TelemetryEstimator

    first = PtyFirmwareServer(
        FirmwareConfig(initial_ticks=(500_000, 500_000)), seed=1, link_path=link_path
    )
    first.start()
    items: queue.Queue = queue.Queue()
    lnk = SerialLink(
        link_path,
        backoff_max_s=0.05,
        on_telemetry=lambda t, host_s: items.put(t),
        on_state_change=items.put,
    )
    estimator = None
    second = None
    try:
        lnk.open()
        assert lnk.firmware is not None
        estimator = TelemetryEstimator.for_firmware(lnk.firmware)

        def drain() -> None:
            while True:
                try:
                    item = items.get_nowait()
                except queue.Empty:
                    return
                if item is LinkState.CONNECTED:
                    estimator.rebaseline()
                elif isinstance(item, Telemetry):
                    estimator.update(item)

        assert eventually(lambda: lnk.telemetry_count >= 20)
        drain()
        first.stop()
        assert lnk.wait_state(LinkState.DISCONNECTED, 2.0)
        later_us = 3_600_000_000  # an hour on: the clock does not run backwards
        second = PtyFirmwareServer(
            FirmwareConfig(initial_time_us=later_us), seed=2, link_path=link_path
        )
        second.start()
        assert lnk.wait_state(LinkState.CONNECTED, 10.0)
        resets_before = estimator.odometry.resets
        pose_before = estimator.pose
        assert eventually(lambda: items.qsize() >= 20)
        drain()
        assert estimator.odometry.resets == resets_before + 1
        assert estimator.odometry.implausible_frames == 0  # no interval spanned the two MCUs
        x, y, _ = estimator.pose
        assert math.hypot(x - pose_before[0], y - pose_before[1]) < 1e-3  # no jump
    finally:
        lnk.close()
        first.stop()
        if second is not None:
            second.stop()


def test_a_hello_of_another_version_is_answered_but_not_flagged_as_corrupt(server, link_path):
    from firmware_bridge.messages import Hello, HelloReply

    port = serial.serial_for_url(link_path, timeout=0.05)
    try:
        port.write(encode(Hello(9), 0))
        decoder = StreamDecoder()
        seen: list = []

        def answered_and_three_frames_later() -> bool:
            seen.extend(d.message for d in decoder.feed(port.read(port.in_waiting or 1)))
            replies = [i for i, m in enumerate(seen) if isinstance(m, HelloReply)]
            return bool(replies) and len(seen) - replies[0] > 3

        assert eventually(answered_and_three_frames_later)
    finally:
        port.close()
    assert server.model.decoder.stats.rejected["version"] == 1
    telemetry = [m for m in seen if isinstance(m, Telemetry)]
    assert telemetry and not any(t.status & StatusFlag.RX_ERROR for t in telemetry)


def test_the_simulator_sends_a_delimiter_before_its_first_frame_to_each_host():
    import socket

    srv = TcpFirmwareServer(FirmwareConfig(), seed=6)
    srv.start()
    try:
        for _ in range(2):  # a second host gets its own leading delimiter
            with socket.create_connection((srv.host, srv.port), timeout=5.0) as sock:
                data = b""
                while data.count(0) < 3:
                    data += sock.recv(4096)
            assert data[:1] == b"\x00"
            frames = StreamDecoder().feed(data)
            assert frames and all(isinstance(d.message, Telemetry) for d in frames)
    finally:
        srv.stop()


def test_a_first_frame_the_line_loses_leaves_the_delimiter_for_the_next_one():
    from firmware_bridge.messages import Stop

    srv = TcpFirmwareServer(FirmwareConfig(), seed=6)  # not started: _send is called directly
    written = []
    srv._write = lambda frame: written.append(frame) or len(frame)
    lost_first = iter([b""])
    srv.noise.apply = lambda frame: next(lost_first, frame)  # the line drops the first frame
    srv._send([Stop(), Stop()])
    assert len(written) == 1 and written[0][:1] == b"\x00"
    srv._send([Stop()])
    assert written[1][:1] != b"\x00"
    srv.close()


def test_the_link_replaces_a_stale_symlink_but_never_a_file(tmp_path):
    precious = tmp_path / "mcu0"
    precious.write_text("someone's notes\n")
    with pytest.raises(FileExistsError, match="not a symlink"):
        PtyFirmwareServer(link_path=str(precious))
    assert precious.read_text() == "someone's notes\n"
    stale = tmp_path / "mcu1"
    stale.symlink_to("/dev/pts/nonexistent")  # what a killed run leaves behind
    server = PtyFirmwareServer(link_path=str(stale))
    try:
        assert os.readlink(stale) == server.device_path
    finally:
        server.close()
    assert not stale.exists() and not stale.is_symlink()
