"""The agent's shell between its callbacks and its tick, on a real Zenoh session with no
links (nothing leaves the process) and a loopback motor controller on simulated time."""

import pytest
from waiting import eventually

from firmware_bridge.motor import open_motor_controller
from fleet.bus import FleetBus
from fleet.messages import Command, FleetStatus
from fleet.mission import mission_from_scenario
from fleet.scenario_files import load_scenario
from fleet.sim.distributed import motor_url, robot_config_toml
from robot_agent.agent import AgentClock, RobotAgent
from robot_agent.config import load_robot_config

ISOLATED = {
    "mode": "peer",
    "scouting": {"multicast": {"enabled": False}},
    "listen": {"endpoints": []},
    "connect": {"endpoints": []},
}


@pytest.fixture
def agent(tmp_path):
    scenario = load_scenario("paper-case-1")
    pose = scenario.robots[0].pose
    url = motor_url("loopback", 1, pose, tmp_path / "r1.jsonl")
    path = tmp_path / "r1.toml"
    path.write_text(robot_config_toml("r1", "t", url, pose, "tcp/127.0.0.1:9"))
    config = load_robot_config(path)
    clock = AgentClock(sim_time=True)
    with FleetBus(ISOLATED, "t") as bus:
        robot = RobotAgent(config, bus, open_motor_controller(config.motor_controller,
                                                              clock=clock.motor_s), clock)  # fmt: skip
        robot._on_mission(bus.keys.mission, mission_from_scenario(scenario, 0.0))
        robot.open_motor()
        yield robot
        robot.shutdown()


def status(seq, state):
    return FleetStatus(session_id="00000000000000a1", seq=seq, stamp_s=0.0, state=state)


def command(seq, action):
    return Command(session_id="00000000000000c1", seq=seq, stamp_s=0.0, action=action)


def test_a_clear_is_not_undone_by_the_status_that_still_says_estop(agent):
    keys = agent.bus.keys
    agent._on_status(keys.status, status(1, "estop"))
    assert agent.tick(1).mode == "estop"
    # the operator's clear and start reach the robot before the ground station's new
    # status does: the old status, already applied, must not latch the e-stop again
    agent._on_command(keys.cmd, command(1, "clear"))
    agent._on_command(keys.cmd, command(2, "start"))
    assert agent.tick(2).mode != "estop"
    assert agent.tick(3).mode != "estop"
    agent._on_status(keys.status, status(2, "running"))
    assert agent.tick(4).mode != "estop"
    assert agent.core.told == "running"


def test_a_new_estop_status_still_latches(agent):
    keys = agent.bus.keys
    agent._on_status(keys.status, status(1, "running"))
    agent.tick(1)
    assert agent.core.told == "running"
    agent._on_status(keys.status, status(2, "estop"))
    assert agent.tick(2).mode == "estop"
    agent._on_status(keys.status, status(3, "running"))  # only a clear unlatches
    assert agent.tick(3).mode == "estop"


def test_a_connected_agent_drops_a_replayed_command_but_never_an_estop(agent):
    """Through the agent's own subscriptions: the session delivers its own puts locally."""
    import threading

    keys, bus = agent.bus.keys, agent.bus
    agent._on_status(keys.status, status(1, "running"))
    agent.connect(threading.Event())
    sender = "00000000000000c2"
    stop = Command(session_id=sender, seq=5, stamp_s=0.0, action="stop")
    replayed_start = Command(session_id=sender, seq=5, stamp_s=0.0, action="start")
    bus.publish(keys.cmd, stop)
    assert eventually(lambda: agent.tick(1) and agent.core.told == "stopped")
    bus.publish(keys.cmd, replayed_start)
    assert eventually(lambda: bus.rejected["replay"] == 1)
    assert agent.tick(2).mode == "stopped"
    for _ in range(2):  # an e-stop is never dropped, not even repeated with its seq
        bus.publish(keys.cmd, Command(session_id=sender, seq=1, stamp_s=0.0, action="estop"))
    assert eventually(lambda: agent.tick(3).mode == "estop")
    assert bus.rejected["replay"] == 1
