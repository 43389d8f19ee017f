"""What an agent measures about itself, for the benchmark: tick cost, jitter, data ages.

Kept in bounded rings (the newest samples), written as JSON by `robot-agent --stats-out`
when the agent exits. Times in milliseconds, memory in MB.
"""

from __future__ import annotations

import collections
import json
import resource
import time
from pathlib import Path

from fleet.cpu_time import threads_cpu_s

SAMPLES_MAX = 100_000


class AgentStats:
    def __init__(self) -> None:
        self.process_start_s = time.monotonic()  # the CLI sets it to its own start
        # each tick's wall time, and its compute: the CPU time of the loop's thread, which
        # leaves out the time the process waited for a core (two cores, many processes)
        self.tick_ms: collections.deque[float] = collections.deque(maxlen=SAMPLES_MAX)
        self.tick_cpu_ms: collections.deque[float] = collections.deque(maxlen=SAMPLES_MAX)
        # the part of each tick's CPU spent standing in for the MCU (with loopback:// the
        # simulated firmware's physics and its side of the wire, which on a robot the MCU
        # does); the tick less this is what the agent itself computes
        self.simulated_cpu_ms: collections.deque[float] = collections.deque(maxlen=SAMPLES_MAX)
        self.jitter_ms: collections.deque[float] = collections.deque(maxlen=SAMPLES_MAX)
        self.target_age_ms: collections.deque[float] = collections.deque(maxlen=SAMPLES_MAX)
        self.first_command_s: float | None = None  # process start → first wheel command
        self.first_drive_s: float | None = None  # process start → first non-zero command
        # from the first tick on (start-up left out): the whole process's CPU time, Zenoh's
        # threads and the simulated motor controller's included, and what its session
        # received (messages, payload bytes), for per-tick and per-second figures
        self._since_first_tick: tuple[float, float, int, int] | None = None
        self._loop_cpu0_s = 0.0  # the loop thread's CPU time at its first tick
        self.loop_cpu_s: float | None = None  # and since then, set by the loop at its end

    def loop_started(self, received: int, received_bytes: int) -> None:
        """At the first tick (in the loop's thread): what the figures from here on are
        counted from."""
        if self._since_first_tick is None:
            self._since_first_tick = (time.monotonic(), _process_cpu_s(), received, received_bytes)
            self._loop_cpu0_s = time.thread_time()

    def loop_ended(self) -> None:
        """In the loop's thread, as it ends: its CPU time since the first tick."""
        if self._since_first_tick is not None:
            self.loop_cpu_s = time.thread_time() - self._loop_cpu0_s

    def tick_done(self, wall_s: float, cpu_s: float, simulated_cpu_s: float) -> None:
        self.tick_ms.append(wall_s * 1e3)
        self.tick_cpu_ms.append(cpu_s * 1e3)
        self.simulated_cpu_ms.append(simulated_cpu_s * 1e3)

    def command_sent(self, driving: bool) -> None:
        now = time.monotonic() - self.process_start_s
        if self.first_command_s is None:
            self.first_command_s = now
        if driving and self.first_drive_s is None:
            self.first_drive_s = now

    def write(
        self, path: Path, ticks: int, deadline_misses: int, received: int = 0,
        received_bytes: int = 0, process_agents: int = 1,
    ) -> None:  # fmt: skip
        """The figures as JSON. In a process of `process_agents` agents (an agent host's)
        the process's CPU time and memory are shared: `cpu_s` and `rss_mb` are this
        agent's even share, `process_rss_mb` the whole process's; `threads_cpu_s` is
        every thread of the process, the other agents' too."""
        process_rss_mb = _peak_rss_mb()
        since = self._since_first_tick
        loop: dict[str, float | int] | None = None
        if since is not None:
            wall0_s, cpu0_s, rx0, rx_bytes0 = since
            loop = {
                "wall_s": time.monotonic() - wall0_s,
                "cpu_s": (_process_cpu_s() - cpu0_s) / process_agents,
                "rx_messages": received - rx0,
                "rx_bytes": received_bytes - rx_bytes0,
                # the loop's thread, ticks and the waits between them; the other threads'
                # CPU by name, since the process started (Zenoh's rx, tx, net, app)
                "loop_thread_cpu_s": self.loop_cpu_s,
                "threads_cpu_s": threads_cpu_s(),
            }
        path.write_text(
            json.dumps(
                {
                    "ticks": ticks,
                    "deadline_misses": deadline_misses,
                    "tick_ms": list(self.tick_ms),
                    "tick_cpu_ms": list(self.tick_cpu_ms),
                    "simulated_cpu_ms": list(self.simulated_cpu_ms),
                    "jitter_ms": list(self.jitter_ms),
                    "target_age_ms": list(self.target_age_ms),
                    "rss_mb": process_rss_mb / process_agents,
                    "process_rss_mb": process_rss_mb,
                    "process_agents": process_agents,
                    "first_command_s": self.first_command_s,
                    "first_drive_s": self.first_drive_s,
                    "loop": loop,  # from the first tick to the end
                }
            )
        )


def _process_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _peak_rss_mb() -> float:
    """This process's peak resident memory: VmHWM (Linux), which starts again at exec.
    Not `ru_maxrss`: a process forked from a large one (a bench that has read recordings)
    and exec'd keeps its parent's figure there."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB
