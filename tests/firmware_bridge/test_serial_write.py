"""A frame written within a deadline on a real pseudo-terminal: it times out only when the
device has not taken every byte, however late the writer gets to check."""

import os
import pty
import time

import pytest
import serial

from firmware_bridge.serial_write import write_within


@pytest.fixture
def pty_port():
    master, slave = pty.openpty()
    port = serial.Serial(os.ttyname(slave), 115200, timeout=0.05, write_timeout=0.05)
    try:
        yield master, port
    finally:
        port.close()
        os.close(slave)
        os.close(master)


def read_exactly(fd, n, within_s=5.0):
    got = b""
    deadline_s = time.monotonic() + within_s
    while len(got) < n and time.monotonic() < deadline_s:
        got += os.read(fd, n - len(got))
    return got


def test_a_frame_the_device_takes_is_written_whatever_the_deadline(pty_port):
    master, port = pty_port
    frame = bytes(range(1, 40)) + b"\x00"
    # a deadline already past when the write returns: every byte went, so no timeout
    for _ in range(20):
        write_within(port, frame, 1e-9)
    assert read_exactly(master, 20 * len(frame)) == 20 * frame


def test_a_device_that_takes_nothing_times_out_near_the_deadline(pty_port):
    master, port = pty_port
    started_s = time.monotonic()
    with pytest.raises(serial.SerialTimeoutException, match="bytes not taken"):
        write_within(port, b"\x55" * (1 << 20), 0.1)  # more than the pty holds; nobody reads
    assert 0.1 <= time.monotonic() - started_s < 5.0
    assert os.read(master, 16) == b"\x55" * 16  # what it did take reached the device


def test_a_port_that_is_not_a_posix_device_keeps_its_own_write():
    port = serial.serial_for_url("loop://", timeout=0.05, write_timeout=0.05)
    try:
        write_within(port, b"hello\x00", 0.05)
        assert port.read(6) == b"hello\x00"
    finally:
        port.close()
