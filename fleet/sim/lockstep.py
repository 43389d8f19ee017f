"""The simulated-time clock of a distributed simulation (`fleet sim-clock`).

As ROS's /clock with use_sim_time, or ArduPilot SITL's --speedup: the clock publishes
tick k at simulated time t = k·period on `sim/clock`; every agent (and the ground
station) does its tick k at t and reports it by publishing its tick-k message (a
`RobotState`, or the ground station's `TargetState`). The clock advances when every
participant whose liveliness token is present has reported, at most `speedup`× real
time (`None`: as fast as they go). A participant whose token goes (killed, frozen past
its lease) stops being waited for. The result does not depend on the machine's load.

Holds: before the first tick at or after each hold time the clock calls `on_hold(t_s)`
and waits for it, so what a run does between ticks (a robot's agent frozen or thawed at
an `[[events]]` time) has happened before any participant can do that tick.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence

from fleet.bus import FleetBus
from fleet.messages import RobotState, SimClock, SimTruth, TargetState
from fleet.scenario import event_applies
from fleet.sim.mocap import MocapFeed

_log = logging.getLogger(__name__)

GROUND = "ground"
# A participant whose token is present but who has not reported for this long (wall s)
# is passed over for this tick, so a wedged process cannot stop the simulation.
REPORT_TIMEOUT_S = 10.0
REPUBLISH_S = 0.25  # while a tick's reports are missing, it goes out again this often


class LockstepClock:
    """Drives the ticks. `run()` returns when `until_s` is reached or `stop` is set."""

    def __init__(
        self, bus: FleetBus, period_s: float, until_s: float, speedup: float | None,
        expect: list[str], mocap: MocapFeed | None = None, holds_s: Sequence[float] = (),
        on_hold: Callable[[float], None] | None = None,
    ) -> None:  # fmt: skip
        self.bus = bus
        self.period_s = period_s
        self.until_s = until_s
        self.speedup = speedup
        self.expect = set(expect)
        self.cv = threading.Condition()
        self.alive: set[str] = set()
        self.reported: dict[int, set[str]] = {}
        self.passed_over = 0
        self.ticks = 0
        self.mocap = mocap
        self.truth_reported: dict[int, set[str]] = {}
        if holds_s and on_hold is None:
            raise ValueError("holds need an on_hold")
        self._holds_s = sorted(holds_s)
        self._on_hold = on_hold

    def connect(self) -> None:
        keys = self.bus.keys
        self.bus.declare_stream(keys.clock, SimClock)
        self.bus.subscribe(keys.robot_states, RobotState, self._on_state)
        self.bus.subscribe(keys.target, TargetState, self._on_target)
        if self.mocap is not None:
            self.bus.subscribe(keys.truths, SimTruth, self._on_truth)
        self.bus.watch_liveliness(keys.alive_all, self._on_alive)

    def _participant(self, key: str) -> str | None:
        keys = self.bus.keys
        if key == keys.alive_ground:
            return GROUND
        return keys.robot_of(key)

    def _on_alive(self, key: str, alive: bool) -> None:
        who = self._participant(key)
        if who is None:
            return
        with self.cv:
            (self.alive.add if alive else self.alive.discard)(who)
            self.cv.notify_all()

    def _report(self, who: str, tick: int | None) -> None:
        if tick is None:
            return
        with self.cv:
            self.reported.setdefault(tick, set()).add(who)
            # wake the clock once a tick, at its last report, not at every one: on a
            # loaded machine each wake of a sleeping thread costs a cold start
            if not self._missing(tick):
                self.cv.notify_all()

    def _done(self, tick: int) -> set[str]:
        """Who has reported tick `tick` (under `cv`); with motion capture a robot's
        truth is part of its report."""
        done = self.reported.get(tick, set())
        if self.mocap is not None:
            truths = self.truth_reported.get(tick, set())
            done = {who for who in done if who == GROUND or who in truths}
        return done

    def _missing(self, tick: int) -> set[str]:
        return self.alive - self._done(tick)

    def _on_truth(self, key: str, truth: SimTruth) -> None:
        assert self.mocap is not None
        with self.cv:
            self.mocap.add(truth)
            if truth.sim_tick is not None:
                self.truth_reported.setdefault(truth.sim_tick, set()).add(truth.robot_id)
                if not self._missing(truth.sim_tick):
                    self.cv.notify_all()

    def _on_state(self, key: str, state: RobotState) -> None:
        self._report(state.robot_id, state.sim_tick)

    def _on_target(self, key: str, target: TargetState) -> None:
        self._report(GROUND, target.sim_tick)

    def wait_for_participants(self, stop: threading.Event, timeout_s: float) -> bool:
        """Wait until every expected participant's token is present."""
        deadline = time.monotonic() + timeout_s
        with self.cv:
            while not self.expect <= self.alive:
                left = deadline - time.monotonic()
                if left <= 0 or stop.is_set():
                    return False
                self.cv.wait(min(left, 0.2))
        return True

    def run(self, stop: threading.Event) -> None:
        keys = self.bus.keys
        start_wall_s = time.monotonic()
        last = math.floor(self.until_s / self.period_s + 1e-9)
        reported_before: list[str] = []
        for tick in range(last + 1):
            if stop.is_set():
                return
            if self.speedup is not None:
                due_s = start_wall_s + tick * self.period_s / self.speedup
                delay_s = due_s - time.monotonic()
                if delay_s > 0:
                    stop.wait(delay_s)
            t_s = tick * self.period_s
            self._hold_if_due(t_s)
            if stop.is_set():
                return
            fix_stamp_s = None
            if self.mocap is not None:
                with self.cv:
                    fixes = self.mocap.fixes(t_s)
                for robot_id, fix in fixes:
                    self.bus.publish(keys.pose_fix(robot_id), fix)
                    fix_stamp_s = fix.stamp_s
            message = SimClock(
                tick=tick, t_s=t_s, period_s=self.period_s, reported=reported_before,
                pose_fix_stamp_s=fix_stamp_s,
            )  # fmt: skip
            self.bus.publish(keys.clock, message)
            reported_before = sorted(
                self._wait_reports(tick, stop, lambda m=message: self.bus.publish(keys.clock, m))
            )
            with self.cv:
                for old in [k for k in self.reported if k <= tick]:
                    del self.reported[old]
                for old in [k for k in self.truth_reported if k <= tick]:
                    del self.truth_reported[old]
            self.ticks = tick + 1

    def _hold_if_due(self, t_s: float) -> None:
        """Call on_hold before the first tick at or after a hold time (the scenario's
        events apply from that step, as `Scenario.alive` has it)."""
        due = False
        while self._holds_s and event_applies(t_s, self._holds_s[0]):
            self._holds_s.pop(0)
            due = True
        if due:
            assert self._on_hold is not None
            self._on_hold(t_s)

    def _wait_reports(
        self, tick: int, stop: threading.Event, republish: Callable[[], None]
    ) -> set[str]:
        """Wait for the tick's reports. While some are missing, the tick is published again
        every REPUBLISH_S: a participant that was away when it went out (a thawed agent
        reconnecting, a late joiner) gets it; the others have done it and ignore it."""
        deadline = time.monotonic() + REPORT_TIMEOUT_S
        next_republish_s = time.monotonic() + REPUBLISH_S
        with self.cv:
            while True:
                done = self._done(tick)
                missing = self.alive - done
                if not missing or stop.is_set():
                    return set(done)
                now_s = time.monotonic()
                left = deadline - now_s
                if left <= 0:
                    self.passed_over += 1
                    _log.warning("tick %d: passed over %s (no report)", tick, sorted(missing))
                    return set(done)
                if now_s >= next_republish_s:
                    republish()  # a non-blocking put, under the lock only for a moment
                    next_republish_s = now_s + REPUBLISH_S
                self.cv.wait(min(left, next_republish_s - now_s))
