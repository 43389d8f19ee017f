"""The link against hand-written firmwares on real ptys: what a bad or stuck device cannot do."""

from __future__ import annotations

import dataclasses
import math
import os

import pytest
from hand_firmware import GOOD_REPLY, HandFirmware
from waiting import eventually

from firmware_bridge.codec import encode
from firmware_bridge.link import LinkDownError, LinkState, LinkWriteTimeoutError, SerialLink
from firmware_bridge.messages import Hello, Pong, SetWheelSpeeds, Telemetry
from fleet import defaults
from fleet.errors import FleetError


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("max_wheel_speed_rad_s", -5.0),
        ("max_wheel_speed_rad_s", math.nan),
        ("max_wheel_speed_rad_s", math.inf),
        ("max_wheel_speed_rad_s", 0.0),
        ("max_wheel_accel_rad_s2", math.nan),
        ("counts_per_rev", 0),
        ("watchdog_ms", 0),
        ("watchdog_ms", 60_000),
        ("telemetry_hz", 0),
        ("telemetry_hz", 5000),
    ],
)
def test_unusable_handshake_values_are_refused_with_a_clear_error(field, value):
    fw = HandFirmware(reply=dataclasses.replace(GOOD_REPLY, **{field: value}))
    try:
        lnk = SerialLink(fw.path, handshake_timeout_s=2.0)
        with pytest.raises(FleetError, match=rf"unusable values.*{field}="):
            lnk.open()
        assert lnk.state is LinkState.CLOSED and lnk.firmware is None
        with pytest.raises(LinkDownError):
            lnk.set_wheel_speeds(3.0, -3.0)
    finally:
        fw.close()


HOST_MAX = defaults.SERIAL_HOST_MAX_WHEEL_SPEED_RAD_S


@pytest.mark.parametrize(
    ("advertised", "expected"), [(10.0, 10.0), (10 * HOST_MAX, HOST_MAX)], ids=["fw", "host"]
)
def test_commands_are_clamped_to_the_firmware_limit_but_never_above_the_host_maximum(
    advertised, expected
):
    fw = HandFirmware(
        reply=dataclasses.replace(GOOD_REPLY, max_wheel_speed_rad_s=advertised),
        keep_reading=True,
    )
    try:
        with SerialLink(fw.path, handshake_timeout_s=2.0) as lnk:
            assert lnk.max_wheel_speed_rad_s == expected
            seq = lnk.set_wheel_speeds(3.0 * advertised, -3.0 * advertised)
            assert eventually(lambda: any(d.seq == seq for d in fw.received()))
        sent = [d.message for d in fw.received() if isinstance(d.message, SetWheelSpeeds)]
        assert sent == [SetWheelSpeeds(expected, -expected)]  # direction kept
    finally:
        fw.close()


def test_the_host_sends_a_delimiter_before_its_first_frame():
    fw = HandFirmware()
    try:
        with SerialLink(fw.path, handshake_timeout_s=2.0):
            pass
        raw = fw.raw_bytes()
        assert raw[:1] == b"\x00"
        assert raw[1:].startswith(encode(Hello(defaults.SERIAL_PROTOCOL_VERSION), 0))
    finally:
        fw.close()


def test_device_closed_mid_handshake_is_a_clear_error():
    fw = HandFirmware(close_on_hello=True)
    try:
        lnk = SerialLink(fw.path, handshake_timeout_s=2.0)
        with pytest.raises(FleetError, match="during the handshake"):
            lnk.open()
        assert lnk.state is LinkState.CLOSED
    finally:
        fw.close()


def drain(fd: int) -> bytes:
    """Everything the host wrote that is waiting on the pty master (non-blocking)."""
    out = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except (BlockingIOError, OSError):
            return out
        if not chunk:
            return out
        out += chunk


def test_a_write_that_cannot_complete_raises_instead_of_pretending():
    assert defaults.SERIAL_WRITE_TIMEOUT_S < defaults.WATCHDOG_S / 2
    fw = HandFirmware(keep_reading=False)  # after the handshake nobody reads: writes pile up
    try:
        with SerialLink(fw.path, handshake_timeout_s=2.0) as lnk:
            assert lnk.write_timeout_s == defaults.SERIAL_WRITE_TIMEOUT_S
            sent = 0
            # An agent that handles a lost device (LinkDownError) handles this one too.
            with pytest.raises(LinkDownError, match="timed out") as raised:
                for _ in range(1_000_000):
                    lnk.set_wheel_speeds(1.0, 1.0)
                    sent += 1
            assert raised.type is LinkWriteTimeoutError
            stats = lnk.stats()
            assert sent > 0 and stats.tx_timeouts == 1
            assert stats.frames_tx == sent + 1  # the HELLO and the frames that went out
            # The device drains its input; the next frame starts with a delimiter, so the
            # remains of the half-written one cannot swallow it.
            drain(fw.master)
            seq = lnk.set_wheel_speeds(2.0, 2.0)
            expected = b"\x00" + encode(SetWheelSpeeds(2.0, 2.0), seq)
            got = bytearray()
            assert eventually(lambda: got.extend(drain(fw.master)) or len(got) >= len(expected))
            assert bytes(got) == expected
    finally:
        fw.close()


def test_rate_windows_and_unclaimed_pongs_stay_bounded_without_stats():
    now_s = [0.0]
    fw = HandFirmware()
    try:
        lnk = SerialLink(fw.path, handshake_timeout_s=2.0, clock=lambda: now_s[0])
        with lnk:
            t = Telemetry(10_000, 1, 2, 0, 0, 0, 0, 0, 9.8, 0, 0)
            fw.write(b"".join(encode(t, (1 + k) & 0xFF) for k in range(300)))
            assert eventually(lambda: lnk.telemetry_count == 300)
            now_s[0] = 5.0  # later: the first 300 frames are out of the 1 s window
            fw.write(b"".join(encode(t, (301 + k) & 0xFF) for k in range(10)))
            fw.write(b"".join(encode(Pong(k, 0), (311 + k) & 0xFF) for k in range(200)))
            assert eventually(lambda: lnk.stats().frames_rx == 511)
            assert len(lnk._rx_times) == 210  # trimmed on append, stats() not needed
            assert len(lnk._pongs) <= 64
            now_s[0] = 5.0 + 2 * defaults.SERIAL_PONG_KEEP_S
            fw.write(encode(Pong(9999, 0), 511 & 0xFF))
            assert eventually(lambda: 9999 in lnk._pongs)
            assert list(lnk._pongs) == [9999]  # the old, unclaimed ones aged out
            assert lnk.stats().rx_frames_per_s == 1.0
    finally:
        fw.close()


@pytest.mark.parametrize(
    "bad",
    [
        {"write_timeout_s": 0.0},
        {"write_timeout_s": math.nan},
        {"handshake_timeout_s": -1.0},
        {"backoff_min_s": 0.0},
        {"backoff_min_s": 2.0, "backoff_max_s": 1.0},
    ],
)
def test_impossible_link_timings_are_refused_before_anything_opens(bad):
    with pytest.raises(FleetError, match="times must be finite and positive"):
        SerialLink("/dev/null-not-opened", **bad)


@pytest.mark.parametrize(("watchdog_s", "telemetry_hz"), [(0.2005, 50), (0.2, 50.5)])
def test_configure_refuses_values_the_frame_cannot_carry(watchdog_s, telemetry_hz):

    link = SerialLink("loop://")
    with pytest.raises(FleetError, match="whole number"):
        link.configure(watchdog_s=watchdog_s, telemetry_hz=telemetry_hz)
    assert link.stats().frames_tx == 0
