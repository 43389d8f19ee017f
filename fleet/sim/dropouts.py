"""A distributed run's scheduled dropouts: freeze a robot's agent (SIGSTOP) when it is to
leave and thaw it (SIGCONT) when it is to return, at the scenario's `[[events]]` times.

A frozen agent is what a robot whose computer hangs looks like to the rest: it publishes
nothing, its liveliness token goes when its lease runs out, and its (simulated) motor
controller's watchdog stops the wheels. In lockstep the times are fleet times: the clock
holds before the first tick at or after an event's time, the runner calls `due(t_s)` and
lets it go on, so no agent does that tick before its signal is in; in real time they
count from the mission's `t0_s`.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable

from fleet.scenario import EventConfig, event_applies

ACTIONS = {"leave": signal.SIGSTOP, "return": signal.SIGCONT}


class DropoutDriver:
    """Sends each event's signal to the robot's agent once its time has come."""

    def __init__(self, events: list[EventConfig], signal_robot: Callable[[str, int], None]) -> None:
        self._pending = sorted(events, key=lambda e: e.at_s)
        self._signal_robot = signal_robot
        self._lock = threading.Lock()
        self._timers: list[threading.Timer] = []

    def due(self, t_s: float) -> None:
        """Execute every event due at fleet time `t_s` (waiting only as long as the
        signal callback does)."""
        with self._lock:
            while self._pending and event_applies(t_s, self._pending[0].at_s):
                event = self._pending.pop(0)
                self._signal_robot(event.robot_id, ACTIONS[event.action])

    @property
    def pending(self) -> bool:
        with self._lock:
            return bool(self._pending)

    def times_s(self) -> list[float]:
        """The pending events' times, each once, in order (the lockstep clock's holds)."""
        with self._lock:
            return sorted({event.at_s for event in self._pending})

    def schedule(self, t0_s: float) -> None:
        """Real time: execute each event at UNIX time t0_s + at_s."""
        for event in self._pending:
            at_s = event.at_s
            timer = threading.Timer(
                max(0.0, t0_s + at_s - time.time()), lambda at_s=at_s: self.due(at_s)
            )
            timer.daemon = True
            timer.start()
            self._timers.append(timer)

    def cancel(self) -> None:
        for timer in self._timers:
            timer.cancel()
