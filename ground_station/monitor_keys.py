"""The operator's keys in the monitor (`ground-station monitor --operator`).

`e` e-stops every robot at once; `c` (clear) and `s` (start) ask first and go on `y`,
any other key cancels; `x` stops. A monitor started without `--operator` watches only
(under the secure profile it presents the monitor's certificate, which may send
nothing): a key says so and sends nothing. `OperatorKeys` is the pure part (a key in,
what to send and what to say out); `terminal_keys` reads single keys from a terminal.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Callable, Iterator

KEYS_HELP = "keys: e e-stop · c clear · s start · x stop"
NOT_PERMITTED = (
    "not permitted: this monitor watches only (ground-station monitor --operator presents "
    "the ground identity); nothing sent"
)
_ASK = {"c": "clear", "s": "start"}
_AT_ONCE = {"e": "estop", "x": "stop"}
_WORDS = {"clear": "clear every robot's e-stop", "start": "start every robot"}


class OperatorKeys:
    """Keys in, (the action to send now or None, what to say) out."""

    def __init__(self, permitted: bool) -> None:
        self.permitted = permitted
        self.pending: str | None = None  # an action that waits for `y`

    def press(self, key: str) -> tuple[str | None, str | None]:
        if key not in _ASK and key not in _AT_ONCE and self.pending is None:
            return None, None  # not one of ours
        if not self.permitted:
            return None, NOT_PERMITTED
        if self.pending is not None:
            action, self.pending = self.pending, None
            if key == "y":
                return action, f"{action}: sending"
            return None, f"{action} cancelled"
        if key in _AT_ONCE:
            return _AT_ONCE[key], f"{_AT_ONCE[key]}: sending"
        self.pending = _ASK[key]
        return None, self.question()

    def question(self) -> str | None:
        """What the pending action asks the operator, until a key answers it."""
        if self.pending is None:
            return None
        return f"{_WORDS[self.pending]}? y to confirm, any other key cancels"


@contextlib.contextmanager
def terminal_keys(on_key: Callable[[str], None], stop: threading.Event) -> Iterator[bool]:
    """Single keys from this process's terminal to `on_key` (a thread of its own) while
    the block runs; yields whether there is a terminal to read them from."""
    if not sys.stdin.isatty():
        yield False
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)  # one key at a time, not echoed; Ctrl-C still a signal

    def read() -> None:
        while not stop.is_set():
            try:
                data = os.read(fd, 1)
            except OSError:
                return
            if not data:
                return
            on_key(data.decode(errors="replace").lower())

    threading.Thread(target=read, name="monitor-keys", daemon=True).start()
    try:
        yield True
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
