"""Child processes of a distributed simulation: start through their commands, wait on
what they print, stop them cleanly, and leave nothing running.

Each child's output goes to its own log file; `wait_for_line` waits (bounded) until a
child has printed a line starting with a given text, such as `router: ` or `ready`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from fleet.errors import FleetError
from fleet.signals import deaf_while_stopping, termination_unwinds

STOP_TIMEOUT_S = 10.0  # from SIGTERM to SIGKILL
# A lockstep recorder draws the view's frames from its file as it closes (seconds for a
# run of minutes): it is given this long before it is killed.
RECORDER_FINISH_TIMEOUT_S = 120.0


ANY_PORT_TCP = "tcp/127.0.0.1:0"  # a router told this listens on a port the system picks
ANY_PORT_TLS = "tls/127.0.0.1:0"


def nowhere_endpoint() -> str:
    """`tcp/127.0.0.1:PORT` where nothing listens right now: for a client that must find no
    router. Never listen on it (another process may take it first): listen on
    `ANY_PORT_TCP` and read the port back with `Child.wait_for_router`."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


def command(module: str, *args: str) -> list[str]:
    """A project command (`robot-agent`, `ground-station`, `fleet`) run by this Python."""
    return [sys.executable, "-m", module, *args]


class Child:
    """One child process; its stdout and stderr go to `log_path`, lines are watched;
    with `stdin_pipe`, `process.stdin` is a pipe to it (else it reads /dev/null)."""

    def __init__(
        self, name: str, argv: list[str], log_path: Path, stdin_pipe: bool = False
    ) -> None:
        self.name = name
        self.argv = argv
        self.log_path = log_path
        self._lines: list[str] = []
        self._terminated = False
        self._cv = threading.Condition()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._log = log_path.open("w")
        self.process = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL, text=True, env=env,
            start_new_session=True,
        )  # fmt: skip
        self._reader = threading.Thread(target=self._read, name=f"log-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self._log.write(line)
            self._log.flush()
            with self._cv:
                self._lines.append(line.rstrip("\n"))
                self._cv.notify_all()
        with self._cv:
            self._cv.notify_all()

    def wait_for_line(self, prefix: str, timeout_s: float) -> str:
        """The first line starting with `prefix`; FleetError if the child exits or times out."""
        return self.wait_for_any((prefix,), timeout_s)

    def wait_for_any(self, prefixes: tuple[str, ...], timeout_s: float, after: int = 0) -> str:
        """The first line from line number `after` on that starts with one of `prefixes`."""
        prefix = prefixes[0]
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                for line in self._lines[after:]:
                    if line.startswith(prefixes):
                        return line
                if self.process.poll() is not None and not self._reader.is_alive():
                    said = next((line for line in reversed(self._lines) if line.strip()), "")
                    raise FleetError(
                        f"{self.name} exited ({self.process.returncode}) before printing "
                        f"{prefix!r}"
                        + (f": {said.strip()}" if said else "")
                        + f"; see {self.log_path}"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise FleetError(f"{self.name} did not print {prefix!r} in {timeout_s:g} s")
                self._cv.wait(min(left, 0.2))

    def wait_for_endpoints(self, timeout_s: float) -> list[str]:
        """The endpoints a router child listens on, as it printed them on one line
        (`router: ENDPOINT …`), each with its real port where it was asked for port 0."""
        return self.wait_for_line("router: ", timeout_s).removeprefix("router: ").split()

    def wait_for_router(self, timeout_s: float) -> str:
        """The (first) endpoint a router child listens on."""
        return self.wait_for_endpoints(timeout_s)[0]

    @property
    def lines(self) -> list[str]:
        with self._cv:
            return list(self._lines)

    def alive(self) -> bool:
        return self.process.poll() is None

    def signal(self, signum: int) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signum)

    def wait_frozen(self, timeout_s: float) -> bool:
        """Wait until every thread of the process is stopped (a SIGSTOP to it has landed);
        False if that did not happen within `timeout_s`. A process that has exited is
        as frozen as it will get."""
        deadline_s = time.monotonic() + timeout_s
        while self.alive():
            states = []
            for stat in Path(f"/proc/{self.process.pid}/task").glob("*/stat"):
                with contextlib.suppress(OSError):  # a thread that has just gone
                    states.append(stat.read_text().rsplit(")", 1)[1].split()[0])
            if states and all(state in ("t", "T") for state in states):
                return True
            if time.monotonic() > deadline_s:
                return False
            time.sleep(0.001)
        return True

    def terminate(self) -> None:
        """Ask it to stop (once: a second SIGTERM can catch Python past its handlers)."""
        if not self._terminated:
            self._terminated = True
            self.signal(signal.SIGCONT)  # a frozen child must be able to handle SIGTERM
            self.signal(signal.SIGTERM)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """SIGTERM, wait, SIGKILL if it will not go; returns the exit code."""
        self.terminate()
        try:
            code = self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            # where it is stuck, into its log, before it goes (our commands dump their
            # threads' stacks on SIGUSR1)
            self.signal(signal.SIGUSR1)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.process.wait(1.0)
            self.signal(signal.SIGKILL)
            code = self.process.wait(5.0)
        self._reader.join(timeout=5.0)
        self._log.close()
        return code


class ChildGroup:
    """Children started in order and stopped in reverse order, whatever happens: also
    when the owner is told to stop by SIGTERM or SIGHUP (`termination_unwinds`)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []
        self._unwinding = contextlib.ExitStack()

    def start(self, name: str, argv: list[str], stdin_pipe: bool = False) -> Child:
        child = Child(name, argv, self.log_dir / f"{name}.log", stdin_pipe)
        self.children.append(child)
        return child

    def stop(self, name: str) -> int | None:
        for child in self.children:
            if child.name == name:
                return child.stop()
        return None

    def stop_all(
        self, last: tuple[str, ...] = ("recorder", "router-b", "router"),
        last_timeout_s: float = STOP_TIMEOUT_S,
    ) -> dict[str, int]:  # fmt: skip
        """SIGTERM every child at once and wait for them; the `last` ones (which must
        outlive the others: the recorder hears their final messages) after, in order,
        each given `last_timeout_s` (RECORDER_FINISH_TIMEOUT_S where a lockstep recorder
        draws the view's frames from its file as it closes)."""
        running = [c for c in reversed(self.children) if not c._log.closed]
        first = [c for c in running if c.name not in last]
        for child in first:
            child.terminate()
        codes = {child.name: child.stop() for child in first}
        for name in last:
            for child in running:
                if child.name == name:
                    codes[name] = child.stop(last_timeout_s)
        return codes

    def __enter__(self) -> ChildGroup:
        self._unwinding.enter_context(termination_unwinds())
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            with deaf_while_stopping():
                self.stop_all()
        finally:
            self._unwinding.close()
