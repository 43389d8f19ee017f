"""A command run on a pseudo-terminal, as an operator runs it in a terminal: what it
draws is collected, keys are typed into it. The monitor's keys need a terminal: their
test and `fleet bench agent`'s operator e-stop use this."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import threading


class PtyChild:
    """`argv` on a pty of its own (200 columns); `close()` stops it and returns its code."""

    def __init__(self, argv: list[str]) -> None:
        self.master, slave = os.openpty()
        env = dict(os.environ, COLUMNS="200", LINES="50", TERM="xterm")
        self.process = subprocess.Popen(
            argv, stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True
        )
        os.close(slave)
        self.output = b""
        self._lock = threading.Lock()
        threading.Thread(target=self._read, name="pty-read", daemon=True).start()

    def _read(self) -> None:
        while True:
            ready, _, _ = select.select([self.master], [], [], 0.5)
            if not ready:
                if self.process.poll() is not None:
                    return
                continue
            try:
                data = os.read(self.master, 65536)
            except OSError:
                return
            if not data:
                return
            with self._lock:
                self.output += data

    def shows(self, text: str) -> bool:
        """`text` has been drawn."""
        with self._lock:
            return text.encode() in self.output

    def press(self, key: str) -> None:
        os.write(self.master, key.encode())

    def close(self) -> int:
        self.process.send_signal(signal.SIGTERM)
        try:
            code = self.process.wait(10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait(10)
        os.close(self.master)
        return code
