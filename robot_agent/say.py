"""What an agent says to its operator (stdout: the journal, under systemd), written by a
thread of its own: a tick that has something to say hands the line over and goes on, so
a terminal or a journal that blocks never delays a tick. Lines that find the queue full
are dropped and counted, and the count is said when there is room again."""

from __future__ import annotations

import queue
import sys
import threading

_QUEUE_LINES = 256
_FLUSH_S = 2.0  # how long `close` waits for the lines still queued


def write_line(text: str) -> None:
    """One line to stdout in one write: the agents of an agent host share its stdout, and
    a `print` writes its text and its newline apart, so two threads' lines could mix."""
    sys.stdout.write(f"{text}\n")
    sys.stdout.flush()


class Say:
    """`say(text)` from any thread; `close()` writes what is left (bounded) and stops."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self._lines: queue.Queue[str | None] = queue.Queue(_QUEUE_LINES)
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.dropped = 0

    def __call__(self, text: str) -> None:
        with self._lock:
            if self._thread is None:
                # started before it is published: `close` from another thread (the
                # process stopping while Zenoh's thread says "router lost") joins only a
                # started thread
                thread = threading.Thread(target=self._write, name="say", daemon=True)
                thread.start()
                self._thread = thread
        try:
            self._lines.put_nowait(f"{self.prefix}{text}")
        except queue.Full:
            with self._lock:
                self.dropped += 1

    def _write(self) -> None:
        said_dropped = 0
        while (line := self._lines.get()) is not None:
            dropped = self.dropped
            if dropped > said_dropped:
                write_line(f"{self.prefix}({dropped - said_dropped} lines dropped: output blocked)")
                said_dropped = dropped
            write_line(line)

    def close(self) -> None:
        with self._lock:
            thread = self._thread
        if thread is None:
            return
        try:
            self._lines.put(None, timeout=_FLUSH_S)
        except queue.Full:
            return  # the output is blocked: what is left goes with the process
        thread.join(_FLUSH_S)
