"""Shared by every firmware-bridge test: no thread or file descriptor may outlive a test."""

from __future__ import annotations

import os
import threading
import time

import pytest


def _open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


@pytest.fixture(autouse=True)
def no_leaked_threads_or_fds():
    """Every test here must join its threads and close its ptys, sockets and ports."""
    threads_before = set(threading.enumerate())
    fds_before = _open_fds()
    yield
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and (
        set(threading.enumerate()) - threads_before or _open_fds() - fds_before
    ):
        time.sleep(0.02)
    assert set(threading.enumerate()) - threads_before == set()
    assert _open_fds() - fds_before == set()
