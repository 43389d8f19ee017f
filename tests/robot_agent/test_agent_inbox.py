"""The agent's shell between its callbacks and its tick, on a real Zenoh session with no
links (nothing leaves the process) and a loopback motor controller on simulated time."""

import math

import pytest
from waiting import eventually

from benchmarks.tick import ISOLATED, paper_case_agent
from fleet.bus import FleetBus
from fleet.messages import Command, FleetStatus


@pytest.fixture
def agent(tmp_path):
    with FleetBus(ISOLATED, "t") as bus:
        robot = paper_case_agent(tmp_path, bus)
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


def test_a_diverged_estimate_is_published_as_unknown_and_never_stops_the_loop(agent):
    """An estimate beyond the ±1e6 m a RobotState carries (a diverged filter, a robot
    configured far off): the tick waits, and its state says the pose is not known."""
    import threading

    published = []
    agent.bus.publish = lambda key, message: published.append(message)
    agent._on_status(agent.bus.keys.status, status(1, "running"))
    agent.connect(threading.Event())
    agent.estimator.ekf.set_pose(2e6, -3e6, 0.5, 0.01, 0.01)
    result = agent.tick(1)
    assert result.mode == "waiting" and result.wheels_rad_s is None
    state = published[0]
    assert (state.x_m, state.y_m, state.bias_x_m, state.radius_m) == (None, None, None, None)


def test_an_agent_configured_from_the_first_pose_fix_waits_for_it_then_starts_there(tmp_path):
    """`initial_pose = "first_pose_fix"`: until a pose fix comes the agent does not know
    where it is and keeps its wheels stopped; the first fix it gets is where it starts
    (not fused with the unknown pose), and from there it drives."""
    from benchmarks.tick import PERIOD_S, _feed
    from fleet.messages import PoseFix

    with FleetBus(ISOLATED, "t") as bus:
        agent = paper_case_agent(tmp_path, bus, first_pose_fix=True)
        try:
            agent.subscribe_streams()
            agent._on_command(bus.keys.cmd, command(1, "start"))
            still_s = agent.config.estimator.still_at_start_s
            tick = 0
            while tick * PERIOD_S <= still_s + 0.1:  # well past the gyro-bias stand-still
                tick += 1
                _feed(agent, [], tick)
                result = agent.tick(None)
                assert result.wheels_rad_s is None
            assert (result.mode, result.reason) == ("waiting", "waiting for the first pose fix")
            assert all(math.isnan(v) for v in agent.estimator.pose)
            fix = PoseFix(stamp_s=tick * PERIOD_S, x_m=1.25, y_m=-0.5, theta_rad=0.75,
                          std_xy_m=0.01, std_theta_rad=0.01)  # fmt: skip
            bus.publish(bus.keys.pose_fix("r1"), fix)
            tick += 1
            _feed(agent, [], tick)
            result = agent.tick(None)
            assert agent.estimator.pose == (1.25, -0.5, 0.75)
            for _ in range(3):
                tick += 1
                _feed(agent, [], tick)
                result = agent.tick(None)
            assert result.mode == "running", result.reason
            assert result.wheels_rad_s is not None
        finally:
            agent.shutdown()


def test_a_motor_fault_the_mcu_reports_is_mode_fault_until_it_clears(tmp_path):
    """The MCU's telemetry says its motor driver faulted (it holds the wheels at zero):
    the agent reports mode `fault` and commands no wheel speeds, whatever it was told;
    once the fault clears it drives again. A latched e-stop still shows first."""
    from benchmarks.tick import PERIOD_S, _feed

    with FleetBus(ISOLATED, "t") as bus:
        agent = paper_case_agent(tmp_path, bus)
        try:
            agent.subscribe_streams()
            agent._on_command(bus.keys.cmd, command(1, "start"))
            tick = 0

            def step():
                nonlocal tick
                tick += 1
                _feed(agent, [], tick)
                return agent.tick(None)

            while tick * PERIOD_S <= agent.config.estimator.still_at_start_s + 0.1:
                result = step()
            assert result.mode == "running", result.reason
            agent.motor.model.set_motor_fault(True)
            results = [step() for _ in range(3)]
            assert [r.mode for r in results[1:]] == ["fault", "fault"]
            assert results[-1].reason == "the motor controller reports a motor fault"
            assert results[-1].wheels_rad_s is None
            agent._on_command(bus.keys.cmd, command(2, "stop"))
            assert step().mode == "fault"  # told to stop, it is still faulted
            agent._on_command(bus.keys.cmd, command(3, "estop"))
            assert step().mode == "estop"
            agent._on_command(bus.keys.cmd, command(4, "clear"))
            agent._on_command(bus.keys.cmd, command(5, "start"))
            assert step().mode == "fault"
            agent.motor.model.set_motor_fault(False)
            results = [step() for _ in range(3)]
            assert results[-1].mode == "running" and results[-1].wheels_rad_s is not None
        finally:
            agent.shutdown()
