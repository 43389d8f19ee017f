"""`ground-station estop` on a lossy link: repeated until every live robot's state shows
it, and the robots that never do named. Real sessions through a real router; the robots
are sessions that lose the first e-stops they are sent, as a bad link would."""

from __future__ import annotations

import threading

from tests_fleet_helpers import robot_state

from fleet.estop_delivery import deliver_estop
from fleet.messages import Command


class LossyRobot:
    """A robot's liveliness token and states at 50 Hz; it goes to estop on the e-stop
    after it has lost `loses` of them (None: it never hears one)."""

    def __init__(self, bus, robot_id: str, loses: int | None) -> None:
        self.bus, self.robot_id, self.loses = bus, robot_id, loses
        self.heard = 0
        self.mode = "running"
        self.token = bus.declare_token(bus.keys.alive_robot(robot_id))
        bus.subscribe(bus.keys.cmd, Command, self._on_command)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._publish, daemon=True)
        self.thread.start()

    def _on_command(self, _key: str, command: Command) -> None:
        if command.action != "estop" or self.loses is None:
            return
        self.heard += 1
        if self.heard > self.loses:
            self.mode = "estop"

    def _publish(self) -> None:
        seq = 0
        while not self.stop.wait(0.02):
            seq += 1
            state = robot_state(self.robot_id, seq=seq, mode=self.mode)
            self.bus.publish(self.bus.keys.robot_state(self.robot_id), state)

    def close(self) -> None:
        self.stop.set()
        self.thread.join()


def test_an_estop_is_repeated_until_every_live_robot_shows_it_and_the_deaf_one_is_named(
    bus_factory,
):
    operator = bus_factory()
    robots = [
        LossyRobot(bus_factory(), "r1", loses=0),
        LossyRobot(bus_factory(), "r2", loses=3),  # the first three e-stops lost
        LossyRobot(bus_factory(), "r3", loses=None),  # never hears one
    ]
    try:
        delivery = deliver_estop(operator, timeout_s=1.5, repeat_s=0.05)
    finally:
        for robot in robots:
            robot.close()
    assert sorted(delivery.confirmed_s) == ["r1", "r2"] and delivery.missing == ["r3"]
    assert delivery.sends >= 4 and robots[1].heard >= 4
    assert delivery.confirmed_s["r1"] < delivery.confirmed_s["r2"] < 1.5
    report = delivery.report(1.5)
    assert "NOT in estop after 1.5 s: r3" in report and "in estop: r1" in report


def test_an_estop_for_one_robot_waits_for_that_robot_alone(bus_factory):
    operator = bus_factory()
    robots = [LossyRobot(bus_factory(), "r1", loses=1), LossyRobot(bus_factory(), "r2", None)]
    try:
        delivery = deliver_estop(operator, "r1", timeout_s=1.5, repeat_s=0.05)
    finally:
        for robot in robots:
            robot.close()
    assert list(delivery.confirmed_s) == ["r1"] and delivery.missing == []
    assert delivery.delivered and delivery.sends >= 2


def test_a_benchs_round_waits_until_the_fleet_is_live_and_names_who_is_still_away(
    bus_factory,
):
    from fleet.sim.estop_rounds import _live_within

    robots, asker = bus_factory(), bus_factory()
    robots.declare_token(robots.keys.alive_robot("r1"))
    # r2 never comes: the wait ends at its bound, with r1 live and r2 away
    assert _live_within(asker, ["r1", "r2"], 0.5) == {"r1"}
    # r2 reconnecting: the wait ends as soon as its token is back
    threading.Timer(0.2, lambda: robots.declare_token(robots.keys.alive_robot("r2"))).start()
    assert _live_within(asker, ["r1", "r2"], 30.0) == {"r1", "r2"}


def test_an_estop_waits_for_the_robots_it_is_told_are_live_before_it_hears_them(bus_factory):
    """No token and no state when it starts (its query came back before the robot's token
    was in, over a slow link): told r1 is live, it repeats, and r1 heard later gets it;
    told nothing, it has no robot to wait for and stops after the first send."""
    operator, robot_bus = bus_factory(), bus_factory()
    late = []
    timer = threading.Timer(0.3, lambda: late.append(LossyRobot(robot_bus, "r1", loses=0)))
    timer.start()
    try:
        delivery = deliver_estop(operator, timeout_s=3.0, repeat_s=0.05, expected={"r1"})
    finally:
        timer.join()
        for robot in late:
            robot.close()
    assert list(delivery.confirmed_s) == ["r1"] and delivery.missing == []
    assert 0.3 <= delivery.confirmed_s["r1"] < 3.0 and delivery.sends >= 2
    alone = deliver_estop(bus_factory(), "r9", timeout_s=3.0, repeat_s=0.05)
    assert alone.confirmed_s == {} and alone.missing == [] and alone.sends == 1
    assert "no live robot heard" in alone.report(3.0)
