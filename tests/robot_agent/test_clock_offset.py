"""A robot whose clock is off the ground station's: found from the targets' stamps, and
corrected (and said) up to a second, refused beyond it, never silently used to
extrapolate the target and the neighbours."""

from __future__ import annotations

import random
import time

import pytest

from benchmarks.tick import ISOLATED
from firmware_bridge.motor import open_motor_controller
from fleet.bus import FleetBus
from fleet.clock_offset import ClockOffset
from fleet.messages import FleetStatus, TargetState
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim.distributed import motor_url, robot_config_toml
from robot_agent.agent import AgentClock, RobotAgent
from robot_agent.config import load_robot_config


def test_the_offset_is_the_least_arrival_minus_stamp_over_the_window():
    offset = ClockOffset(window_s=10.0, min_samples=20)
    rng = random.Random(4)
    for k in range(19):
        offset.add(100.0 + 0.05 * k, 100.0 + 0.05 * k - 0.2 - 0.001 - rng.expovariate(200))
    assert offset.estimate_s() is None  # too few yet
    for k in range(19, 200):
        offset.add(100.0 + 0.05 * k, 100.0 + 0.05 * k - 0.2 - 0.001 - rng.expovariate(200))
    assert offset.estimate_s() == pytest.approx(0.201, abs=0.001)
    # the clock stepped: the old samples leave the window
    for k in range(200, 500):
        offset.add(100.0 + 0.05 * k, 100.0 + 0.05 * k - 0.001)
    assert offset.estimate_s() == pytest.approx(0.001, abs=1e-9)


def test_a_released_backlog_is_delay_not_offset_and_moves_nothing():
    """A synchronised clock on a WLAN link: quiet at first, then the link stalls and,
    its session dropped, the old samples leave the window; what comes back is a backlog
    released at once, every delay 0.57 s or more and spread. Its least is no offset."""
    offset = ClockOffset(window_s=10.0, min_samples=20)
    rng = random.Random(5)
    for k in range(200):  # 10 s of targets at 20 Hz, 25 ± 20 ms on the way
        sent_s = 100.0 + 0.05 * k
        offset.add(sent_s + max(0.002, rng.gauss(0.025, 0.02)), sent_s)
    assert offset.estimate_s() == pytest.approx(0.0, abs=0.01)
    for k in range(120):  # 11 s of silence, then 2.4 s of targets released in 0.12 s
        sent_s = 119.0 + 0.02 * k
        offset.add(121.83 + 0.001 * k + rng.uniform(0.0, 0.001), sent_s)
    assert offset.estimate_s() is None  # no floor: a 0.57 s "offset" would be wrong
    for k in range(200):  # the link flows again: the floor comes back
        sent_s = 122.0 + 0.05 * k
        offset.add(sent_s + max(0.002, rng.gauss(0.025, 0.02)), sent_s)
    assert offset.estimate_s() == pytest.approx(0.0, abs=0.01)


def _agent(tmp_path, bus, offset_s: float) -> RobotAgent:
    scenario = load_scenario("paper-case-1")
    pose = scenario.robots[0].pose
    path = tmp_path / "r1.toml"
    url = motor_url("loopback", 1, pose, tmp_path / "r1.jsonl")
    path.write_text(robot_config_toml("r1", bus.keys.fleet_id, url, pose, "tcp/127.0.0.1:9"))
    config = load_robot_config(path)
    clock = AgentClock(sim_time=False, offset_s=offset_s)
    agent = RobotAgent(config, bus, open_motor_controller(config.motor_controller), clock)
    agent._on_mission(bus.keys.mission, mission_from_scenario(scenario, time.time()))
    agent.open_motor()
    return agent


def _targets_from_the_ground(agent: RobotAgent, count: int = 120) -> None:
    """Targets stamped by the ground station's clock (the machine's) as they are sent."""
    for seq in range(1, count + 1):
        target = TargetState(
            seq=seq, stamp_s=time.time(), x_m=0.0, y_m=0.0, vx_m_s=0.0, vy_m_s=0.0, source="model"
        )
        agent._on_target(agent.keys.target, target)


def test_a_clock_200_ms_ahead_is_found_and_corrected(tmp_path):
    with FleetBus(ISOLATED, "t") as bus:
        agent = _agent(tmp_path, bus, offset_s=0.2)
        try:
            assert agent.now_s() - time.time() == pytest.approx(0.2, abs=0.01)
            _targets_from_the_ground(agent)
            agent.check_clock()
            assert agent.time.correction_s == pytest.approx(0.2, abs=0.01)
            assert agent.now_s() - time.time() == pytest.approx(0.0, abs=0.01)
            result = agent.tick(None)
            assert "clock" not in result.reason
        finally:
            agent.shutdown()


def test_a_clock_two_seconds_off_makes_the_robot_wait_and_say_why(tmp_path):
    with FleetBus(ISOLATED, "t") as bus:
        agent = _agent(tmp_path, bus, offset_s=-2.0)
        try:
            started = FleetStatus(
                session_id="00000000000000a1", seq=1, stamp_s=0.0, state="running"
            )
            agent._on_status(agent.keys.status, started)
            _targets_from_the_ground(agent)
            time.sleep(0.05)  # the motor controller's first telemetry
            result = agent.tick(None)
            assert result.mode == "waiting"
            assert "clock -2.00 s off the ground station's" in result.reason
            assert agent.time.correction_s == 0.0  # not hidden by a correction
        finally:
            agent.shutdown()
