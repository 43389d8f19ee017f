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

    def loop_started(self, received: int, received_bytes: int) -> None:
        """At the first tick: what the figures from here on are counted from."""
        if self._since_first_tick is None:
            self._since_first_tick = (time.monotonic(), _process_cpu_s(), received, received_bytes)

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
        received_bytes: int = 0,
    ) -> None:  # fmt: skip
        rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB
        since = self._since_first_tick
        loop: dict[str, float | int] | None = None
        if since is not None:
            wall0_s, cpu0_s, rx0, rx_bytes0 = since
            loop = {
                "wall_s": time.monotonic() - wall0_s,
                "cpu_s": _process_cpu_s() - cpu0_s,
                "rx_messages": received - rx0,
                "rx_bytes": received_bytes - rx_bytes0,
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
                    "rss_mb": rss_mb,
                    "first_command_s": self.first_command_s,
                    "first_drive_s": self.first_drive_s,
                    "loop": loop,  # from the first tick to the end
                }
            )
        )


def _process_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime
