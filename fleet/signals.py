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
from collections.abc import Callable, Iterator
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
def _handled(
    signums: tuple[signal.Signals, ...], handler: Callable[[int, FrameType | None], None]
) -> Iterator[None]:
    """Inside the block, `handler` takes `signums`; the handlers before come back after.
    Only the main thread can set handlers; elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, handler) for s in signums}
    try:
        yield
    finally:
        for signum, before in previous.items():
            signal.signal(signum, before)


def termination_unwinds() -> contextlib.AbstractContextManager[None]:
    """Inside the block, SIGTERM and SIGHUP (a closed terminal) unwind like Ctrl-C, so the
    `finally` and `with` blocks of a process that started children run and stop them.
    By default either signal ends the process on the spot, leaving its children (each in
    a session of its own) running. Main thread only (`_handled`)."""

    def on_signal(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    return _handled((signal.SIGTERM, signal.SIGHUP), on_signal)


def deaf_while_stopping() -> contextlib.AbstractContextManager[None]:
    """Inside the block, SIGINT, SIGTERM and SIGHUP do nothing: a process stopping its
    children is not cut short by a second signal (a supervisor that sends SIGTERM to a
    process group, then again to each process; a second Ctrl-C), which would leave the
    children not yet stopped running without a parent. Main thread only (`_handled`)."""
    return _handled((signal.SIGINT, signal.SIGTERM, signal.SIGHUP), lambda signum, frame: None)
