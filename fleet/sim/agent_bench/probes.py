"""What `fleet bench agent` measures a running fleet with: the agents' states (modes, first
e-stop), a Zenoh latency probe through the router, CPU time from /proc."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable

import numpy as np

from fleet.cpu_time import cpu_time_s, stat_cpu_s
from fleet.errors import FleetError

__all__ = ["LatencyProbe", "StateWatch", "cpu_time_s", "percentile", "stat_cpu_s"]

PROBE_WARMUP_TIMEOUT_S = 10.0


def percentile(values: list[float], q: float, what: str) -> float:
    if not values:
        raise FleetError(f"no samples of {what}")
    return float(np.percentile(np.asarray(values, dtype=np.float64), q))


class StateWatch:
    """The agents' RobotStates, parsed cheaply: the latest mode of each robot and the stamp
    of each robot's first `estop` state. A session of its own, closed when done."""

    def __init__(self, router: str, fleet_id: str) -> None:
        from fleet.bus import FleetBus
        from fleet.zenoh_config import client_config_dict

        self.bus = FleetBus(client_config_dict("local", [router]), fleet_id)
        self.cv = threading.Condition()
        self.mode: dict[str, str] = {}
        self.reason: dict[str, str] = {}
        self.front: dict[str, str | None] = {}  # the robot each one follows in its ring
        self.arrived_s: dict[str, float] = {}  # monotonic time its newest state arrived
        self.first_estop_s: dict[str, float] = {}

    def __enter__(self) -> StateWatch:
        self.bus.open()
        self.bus.subscribe_raw(self.bus.keys.robot_states, self._on_state)
        return self

    def __exit__(self, *exc: object) -> None:
        self.bus.close()

    def _on_state(self, key: str, payload: bytes, encoding: str) -> None:
        robot = self.bus.keys.robot_of(key)
        if robot is None:
            return
        try:
            state = json.loads(payload)
            mode, stamp_s = str(state["mode"]), float(state["stamp_s"])
        except (ValueError, KeyError, TypeError):
            return
        with self.cv:
            self.mode[robot] = mode
            self.reason[robot] = str(state.get("reason", ""))
            front = state.get("front_id")
            self.front[robot] = front if isinstance(front, str) else None
            self.arrived_s[robot] = time.monotonic()
            if mode == "estop" and robot not in self.first_estop_s:
                self.first_estop_s[robot] = stamp_s
            self.cv.notify_all()

    def wait(self, done: Callable[[], bool], timeout_s: float, what: str) -> float:
        """Wait until `done()` (called under the lock, at each state); FleetError naming
        `what` if not within `timeout_s`. Returns the monotonic time it became true."""
        with self.cv:
            if not self.cv.wait_for(done, timeout=timeout_s):
                raise FleetError(
                    f"{what} within {timeout_s:g} s; modes now {self.mode}, fronts {self.front}"
                )
            return time.monotonic()


class LatencyProbe:
    """Timestamped messages from one Zenoh session to another through the router."""

    def __init__(self, router: str, fleet_id: str) -> None:
        from fleet.bus import FleetBus
        from fleet.zenoh_config import client_config_dict

        config = client_config_dict("local", [router])
        self.sender = FleetBus(config, fleet_id)
        self.receiver = FleetBus(config, fleet_id)
        self.key = f"{self.sender.keys.root}/bench/probe"
        self.cv = threading.Condition()
        self.latency_ms: list[float] = []
        self.received = 0
        self.sent = 0

    def __enter__(self) -> LatencyProbe:
        from fleet.messages import PositionFix

        self.receiver.open()
        self.sender.open()
        self.receiver.subscribe_raw(self.key, self._on_sample)
        # a declared real-time stream (batched, DROP): the agents' streams go that way
        self.sender.declare_stream(self.key, PositionFix, realtime=True)
        return self

    def __exit__(self, *exc: object) -> None:
        self.sender.close()
        self.receiver.close()

    def _on_sample(self, key: str, payload: bytes, encoding: str) -> None:
        now_s = time.time()
        try:
            sent_s = float(json.loads(payload)["stamp_s"])
        except (ValueError, KeyError, TypeError):
            return
        with self.cv:
            self.latency_ms.append((now_s - sent_s) * 1e3)
            self.received += 1
            self.cv.notify_all()

    def _put(self, seq: int) -> None:
        from fleet.messages import PositionFix

        now_s = time.time()
        self.sender.publish(
            self.key, PositionFix(seq=seq, stamp_s=now_s, x_m=0.0, y_m=0.0, std_m=1.0)
        )

    def warm_up(self) -> None:
        """Put until the receiver has one (the subscription has reached the router)."""
        deadline_s = time.monotonic() + PROBE_WARMUP_TIMEOUT_S
        while True:
            self._put(0)
            with self.cv:
                if self.cv.wait_for(lambda: self.received > 0, timeout=0.05):
                    break
            if time.monotonic() > deadline_s:
                raise FleetError(
                    f"the latency probe received nothing in {PROBE_WARMUP_TIMEOUT_S:g} s"
                )
        time.sleep(0.1)  # the stragglers of the warm-up arrive and are dropped
        with self.cv:
            self.latency_ms.clear()
            self.received = 0

    def run(self, duration_s: float, hz: float) -> None:
        """Put at `hz` for `duration_s` (wall clock), then wait briefly for the last ones."""
        period_s = 1.0 / hz
        start_s = next_s = time.monotonic()
        while next_s < start_s + duration_s:
            delay_s = next_s - time.monotonic()
            if delay_s > 0:
                time.sleep(delay_s)
            elif -delay_s > period_s:
                next_s = time.monotonic()  # late (a busy machine): no burst to catch up
            self.sent += 1
            self._put(self.sent)
            next_s += period_s
        with self.cv:
            self.cv.wait_for(lambda: self.received >= self.sent, timeout=1.0)
