"""Recording the fleet: every data key of the fleet into an MCAP file, as it arrives.

Each message is logged at the time it arrived (UNIX time), or, recording a lockstep
simulation (`sim_time`), at the fleet clock's time: the newest `SimClock` heard when it
was taken from its queue (the clock's queue first), so a message lands at its own tick or
a tick or two after it; before the first tick, at its own stamp. The raw keys and the
view's frames then share one timeline."""

from __future__ import annotations

import contextlib
import threading
from pathlib import Path

from fleet.bus import FleetBus
from fleet.messages import (
    FleetMessage,
    FleetStatus,
    MessageRejectedError,
    Mission,
    SimClock,
    encode,
)
from fleet.recording import McapRecorder

# The recorder takes what arrived this often: one wake-up for many messages, instead of
# one per message (a fleet of five sends some 800 a second).
DRAIN_PERIOD_S = 0.02


class FleetRecording:
    """Records every fleet key into an MCAP file from a thread of its own; `close()`."""

    def __init__(self, bus: FleetBus, path: Path, sim_time: bool = False) -> None:
        self.recorder = McapRecorder(path, bus.keys)
        self._sim_time = sim_time
        self._fleet_ns: int | None = None  # sim_time: the fleet clock's newest time
        self._clock_key = bus.keys.clock
        # the clock first: what arrived after a tick is logged at that tick's time
        patterns = sorted(bus.keys.recorded_patterns(), key=lambda p: p != bus.keys.clock)
        self._queues = [bus.subscribe_raw_queue(p) for p in patterns]
        # Mission and status are published only on change: ask for them too, so that a
        # recording started late still holds the mission that plots need.
        for key, model in ((bus.keys.mission, Mission), (bus.keys.status, FleetStatus)):
            answers, _ = bus.query(key, model, timeout_s=1.0)
            for answer in answers:
                self._record(key, encode(answer), answer.encoding())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    @property
    def recorded(self) -> int:
        return self.recorder.recorded

    @property
    def rejected(self) -> int:
        return self.recorder.rejected

    def _record(
        self, key: str, payload: bytes, encoding: str, checked: FleetMessage | None = None
    ) -> None:
        record = self.recorder.record
        if not self._sim_time:
            record(key, payload, encoding, checked=checked)  # at its arrival
        elif self._fleet_ns is None:
            record(key, payload, encoding, at_stamp=True, checked=checked)  # no tick yet
        else:
            record(key, payload, encoding, self._fleet_ns, checked=checked)

    def _drain(self) -> None:
        for queue in self._queues:
            for key, payload, encoding in queue.drain():
                checked = None
                if self._sim_time and key == self._clock_key:
                    with contextlib.suppress(MessageRejectedError):  # counted below
                        checked = self.recorder.check(key, payload, encoding)
                    if isinstance(checked, SimClock):  # a tick: logged at its own time
                        self._fleet_ns = max(self._fleet_ns or 0, round(checked.t_s * 1e9))
                self._record(key, payload, encoding, checked)

    def _run(self) -> None:
        while not self._stop.wait(DRAIN_PERIOD_S):
            self._drain()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)
        self._drain()
        self.recorder.close()


def start_recording(bus: FleetBus, path: Path, sim_time: bool = False) -> FleetRecording:
    """Record every valid message on the fleet's keys until `close()`."""
    return FleetRecording(bus, path, sim_time)
