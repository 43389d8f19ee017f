"""How every command stops: Ctrl-C (SIGINT) and SIGTERM (systemd, docker, kill) set one
event that the command's loop watches, so it stops the wheels, closes its session and
exits 0 the same way for both.

Both signals are set explicitly, never left to Python's KeyboardInterrupt: a process that
a shell starts in the background inherits SIGINT ignored, and would never see Ctrl-C.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (call from the main thread, once per command)."""
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for stopping in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stopping, on_signal)
    return stop


@contextlib.contextmanager
def termination_unwinds() -> Iterator[None]:
    """Inside the block, SIGTERM and SIGHUP (a closed terminal) unwind like Ctrl-C, so the
    `finally` and `with` blocks of a process that started children run and stop them.
    By default either signal ends the process on the spot, leaving its children (each in
    a session of its own) running. Only the main thread can set handlers; elsewhere the
    block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def deaf_while_stopping() -> Iterator[None]:
    """Inside the block, SIGINT, SIGTERM and SIGHUP do nothing: a process stopping its
    children is not cut short by a second signal (a supervisor that sends SIGTERM to a
    process group, then again to each process; a second Ctrl-C), which would leave the
    children not yet stopped running without a parent. Main thread only, as above."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    stopping = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {s: signal.signal(s, lambda signum, frame: None) for s in stopping}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
