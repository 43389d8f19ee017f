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


def two_agents_state(robot_id, session_id, seq, stamp_s, bias, sim_tick=None):
    from fleet.messages import RobotState

    return RobotState(
        session_id=session_id, robot_id=robot_id, seq=seq, stamp_s=stamp_s, x_m=bias[0],
        y_m=bias[1], theta_rad=0.0, bias_x_m=bias[0], bias_y_m=bias[1], phase_rad=None,
        radius_m=None, v_m_s=0.0, w_rad_s=0.0, mode="waiting", reason="", front_id=None,
        target_age_s=None, link="connected", rejected=0, deadline_misses=0, sim_tick=sim_tick,
    )  # fmt: skip


def test_two_agents_on_one_robot_id_are_both_kept_until_one_is_no_longer_heard(agent):
    """Another robot's id published by two agents (a copied config): each one's newest
    state is kept, and the one the ring does not use goes to the tick as a repeller; an
    agent silent for long (a restarted one's old session) is forgotten."""
    a, b = "00000000000000a2", "00000000000000b2"
    agent._on_state("k", two_agents_state("r2", a, 1, 10.0, (1.0, 0.0), sim_tick=1))
    assert agent.agents.shared == set()
    agent._on_state("k", two_agents_state("r2", b, 1, 10.01, (3.0, 0.0), sim_tick=1))
    agent._on_state("k", two_agents_state("r2", a, 2, 10.02, (1.0, 0.1), sim_tick=2))
    assert agent.agents.shared == {"r2"}
    by_session = agent.agents.by_id["r2"]
    assert {s.session_id: s.bias_y_m for s in by_session.values()} == {a: 0.1, b: 0.0}
    captured = {}
    tick = agent.core.tick

    def spy(*args, **kwargs):
        captured.update(kwargs, neighbours=args[5])
        return tick(*args, **kwargs)

    agent.core.tick = spy
    agent.tick(3)
    assert captured["neighbours"]["r2"].session_id == a  # the newest, for the ring
    assert [s.session_id for s in captured["also_there"]] == [b]  # the other, a repeller
    agent._on_state("k", two_agents_state("r2", a, 3, 16.0, (1.0, 0.2), sim_tick=3))  # b: 6 s
    assert agent.agents.shared == set() and set(agent.agents.by_id["r2"]) == {a}


def test_a_state_on_its_own_key_from_another_agent_is_a_duplicate_id(agent):
    import time

    from fleet.errors import FleetError
    from robot_agent.identity import check_id_free

    agent.subscribe_streams()
    other = "00000000000000e1"
    agent.as_self = two_agents_state("r1", other, 1, agent.now_s(), (0.0, 0.0))
    result = agent.tick(None)
    assert result.mode == "waiting" and result.reason.startswith("duplicate robot id")
    agent.time.sim_now_s += 1.0  # that agent no longer heard: this one goes on
    assert not agent.tick(None).reason.startswith("duplicate robot id")
    # a token held by another session: refused, saying when that agent was last heard
    agent.bus.declare_token(agent.keys.alive_robot("r1"))
    wall = two_agents_state("r1", other, 2, time.time() - 0.25, (0.0, 0.0))
    with pytest.raises(FleetError, match=r"robot id r1 is taken: .* was heard 0\.[23] s ago"):
        check_id_free(agent.bus, "r1", lambda: wall, 0.0, wall_clock=True)
    with pytest.raises(FleetError, match=r"is taken: .* no state of it was heard within 0 s"):
        check_id_free(agent.bus, "r1", lambda: None, 0.0, wall_clock=True)


def test_the_loop_never_writes_to_stdout_itself_and_a_blocked_output_never_holds_a_tick(
    agent, monkeypatch
):
    """What a tick has to say (an e-stop heard, here) goes through a queue to a thread of
    its own: with the output blocked, ticks go on; once it unblocks, the line is there."""
    import sys
    import threading

    blocked, writers, written = threading.Event(), set(), []

    class Output:
        def write(self, text):
            writers.add(threading.current_thread().name)
            blocked.wait()
            written.append(text)
            return len(text)

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stdout", Output())
    done = []

    def loop():
        agent._on_command(agent.keys.cmd, command(1, "estop"))
        for tick in range(1, 6):
            done.append(agent.tick(tick).mode)

    thread = threading.Thread(target=loop, name="loop")
    thread.start()
    thread.join(30.0)
    assert not thread.is_alive() and done == ["estop"] * 5  # never held by the output
    blocked.set()
    agent.say.close()
    assert writers == {"say"}
    assert any("robot-agent r1: e-stop heard before its first tick" in t for t in written)
