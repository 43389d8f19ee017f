"""The distributed run's dropout driver: each event's signal, once, in time order, at
fleet time (lockstep ticks) or at wall time from t0 (real time)."""

import signal
import threading
import time

from fleet.scenario import EventConfig
from fleet.sim.dropouts import DropoutDriver

EVENTS = [
    EventConfig(at_s=6.0, robot_id="r3", action="return"),
    EventConfig(at_s=3.0, robot_id="r3", action="leave"),
    EventConfig(at_s=3.0, robot_id="r1", action="leave"),
]


def test_events_go_out_once_in_time_order_as_fleet_time_reaches_them():
    sent = []
    driver = DropoutDriver(EVENTS, lambda robot_id, signum: sent.append((robot_id, signum)))
    driver.due(2.98)
    assert sent == []
    driver.due(3.0)
    assert sorted(sent) == [("r1", signal.SIGSTOP), ("r3", signal.SIGSTOP)]
    driver.due(3.02)
    driver.due(5.0)
    assert len(sent) == 2
    driver.due(7.0)  # a tick past the return (the clock may skip a frozen agent's ticks)
    assert sent[-1] == ("r3", signal.SIGCONT) and len(sent) == 3
    driver.due(9.0)
    assert len(sent) == 3


def test_in_real_time_each_event_fires_at_t0_plus_its_time_and_cancel_stops_the_rest():
    fired = threading.Event()
    sent = []

    def on_signal(robot_id, signum):
        sent.append((robot_id, signum, time.time()))
        fired.set()

    events = [EventConfig(at_s=0.05, robot_id="r2", action="leave"),
              EventConfig(at_s=30.0, robot_id="r2", action="return")]  # fmt: skip
    driver = DropoutDriver(events, on_signal)
    t0_s = time.time()
    driver.schedule(t0_s)
    assert fired.wait(10.0)
    driver.cancel()
    assert [(r, s) for r, s, _ in sent] == [("r2", signal.SIGSTOP)]
    assert sent[0][2] >= t0_s + 0.05


def test_the_lockstep_clock_holds_at_each_pending_time_once():
    driver = DropoutDriver(EVENTS, lambda robot_id, signum: None)
    assert driver.pending and driver.times_s() == [3.0, 6.0]
    driver.due(3.0)
    assert driver.times_s() == [6.0]
    driver.due(6.0)
    assert not driver.pending and driver.times_s() == []
