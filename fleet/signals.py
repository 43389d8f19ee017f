"""How every command stops: Ctrl-C (SIGINT) and SIGTERM (systemd, docker, kill) set one
event that the command's loop watches, so it stops the wheels, closes its session and
exits 0 the same way for both.

Both signals are set explicitly, never left to Python's KeyboardInterrupt: a process that
a shell starts in the background inherits SIGINT ignored, and would never see Ctrl-C.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (call from the main thread, once per command)."""
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for stopping in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stopping, on_signal)
    return stop
