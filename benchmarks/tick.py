"""One robot agent's tick in-process, hot and once per period, with where its time goes.

`uv run python -m benchmarks.tick [--rounds 400] [--profile]`. A `RobotAgent` on a real
Zenoh session with no links (nothing leaves the process) and a loopback motor controller
on simulated time runs `paper-case-1`'s robot 1 in mode `running`: before every tick a
fresh target and the four other robots' states are put on the session, and the tick drains
and validates them from its rings as the agent's loop does, runs the EKF on the telemetry,
the control law, commands the wheels and publishes its RobotState and SimTruth through
declared publishers, as the agent does. Each tick's CPU time is taken with the thread's
clock (as `fleet bench agent` does), whole and less what the thread spent standing in for
the MCU (the loopback firmware's physics and its side of the wire: what a robot's agent
would not compute): `hot`, ticks back to back; `once per 20 ms`, one tick after sleeping
a period, as the agent's loop does. Rounds alternate, so the machine's load falls on both
alike.
`--profile` prints a cProfile of the hot ticks by cumulative time.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import math
import pstats
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from firmware_bridge.motor import open_motor_controller
from fleet.bus import FleetBus
from fleet.messages import Command, RobotState, SimTruth, TargetState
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
PERIOD_S = 0.02


def paper_case_agent(folder: Path, bus: FleetBus, first_pose_fix: bool = False) -> RobotAgent:
    """Robot 1 of `paper-case-1` on `bus`: a loopback motor controller (opened) on
    simulated time, and the mission (not started). The tests use it too; with
    `first_pose_fix` its configuration has it wait for a pose fix to know where it is."""
    scenario = load_scenario("paper-case-1")
    pose = scenario.robots[0].pose
    url = motor_url("loopback", 1, pose, folder / "r1.jsonl")
    path = folder / "r1.toml"
    text = robot_config_toml("r1", bus.keys.fleet_id, url, pose, "tcp/127.0.0.1:9")
    if first_pose_fix:
        text = "\n".join(
            'initial_pose = "first_pose_fix"' if line.startswith("initial_pose") else line
            for line in text.splitlines()
        )
    path.write_text(text)
    config = load_robot_config(path)
    clock = AgentClock(sim_time=True)
    motor = open_motor_controller(config.motor_controller, clock=clock.motor_s)
    agent = RobotAgent(config, bus, motor, clock)
    agent._on_mission(bus.keys.mission, mission_from_scenario(scenario, 0.0))
    agent.open_motor()
    return agent


@contextlib.contextmanager
def running_agent(folder: Path) -> Iterator[tuple[RobotAgent, list[RobotState], float]]:
    """Robot 1 of `paper-case-1`, running, and the other robots' states to feed it."""
    with FleetBus(ISOLATED, "t") as bus:
        agent = paper_case_agent(folder, bus)
        agent.subscribe_streams()
        # its own streams through declared publishers, as `RobotAgent.connect` declares them
        bus.declare_stream(bus.keys.robot_state("r1"), RobotState, realtime=True)
        bus.declare_stream(bus.keys.truth("r1"), SimTruth, realtime=True)
        agent._on_command(bus.keys.cmd, Command(session_id="0" * 16, seq=1, stamp_s=0.0,
                                                action="start"))  # fmt: skip
        others = []
        for k, robot in enumerate(load_scenario("paper-case-1").robots[1:], start=2):
            x, y, theta = robot.pose
            others.append(RobotState(
                robot_id=f"r{k}", seq=0, stamp_s=0.0, x_m=x, y_m=y, theta_rad=theta,
                bias_x_m=x, bias_y_m=y, phase_rad=math.atan2(y, x), radius_m=math.hypot(x, y),
                v_m_s=0.0, w_rad_s=0.0, mode="running", reason="", front_id=None,
                target_age_s=0.0, link="connected", rejected=0, deadline_misses=0,
            ))  # fmt: skip
        try:
            yield agent, others, agent.config.estimator.still_at_start_s
        finally:
            agent.shutdown()


@contextlib.contextmanager
def warmed_agent(folder: Path) -> Iterator[tuple[RobotAgent, list[RobotState], int]]:
    """`running_agent`'s agent ticked past its gyro-bias stand-still, and the last tick."""
    with running_agent(folder) as (agent, others, still_s):
        tick = 0
        while tick * PERIOD_S <= still_s + 0.1:
            tick += 1
            _feed(agent, others, tick)
            agent.tick(None)
        yield agent, others, tick


def _feed(agent: RobotAgent, others: list[RobotState], tick: int) -> None:
    """This tick's target and neighbours' states, put on the session for the tick to drain."""
    now_s = tick * PERIOD_S
    agent.time.sim_now_s = now_s
    bus, keys = agent.bus, agent.keys
    target = TargetState(seq=tick, stamp_s=now_s, x_m=0.0, y_m=0.0, vx_m_s=0.0, vy_m_s=0.0,
                         source="model")  # fmt: skip
    bus.publish(keys.target, target)
    for state in others:
        update = {"stamp_s": now_s, "seq": tick}
        bus.publish(keys.robot_state(state.robot_id), state.model_copy(update=update))


def _tick_cpu_us(agent: RobotAgent, others: list[RobotState], tick: int) -> tuple[float, float]:
    """The tick's CPU time, and that less the simulated MCU's (µs)."""
    _feed(agent, others, tick)
    result = agent.tick(None)
    assert result.mode == "running", result.reason
    total_us = agent.stats.tick_cpu_ms[-1] * 1e3
    return total_us, total_us - agent.stats.simulated_cpu_ms[-1] * 1e3


def _q(values: list[float], p: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(p * len(ordered)))]


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--rounds", type=int, default=400)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder, warmed_agent(Path(folder)) as run:
        agent, others, tick = run
        hot: list[tuple[float, float]] = []
        cadenced: list[tuple[float, float]] = []
        for _ in range(args.rounds):
            tick += 1
            _tick_cpu_us(agent, others, tick)  # warm
            tick += 1
            hot.append(_tick_cpu_us(agent, others, tick))
            time.sleep(PERIOD_S)
            tick += 1
            cadenced.append(_tick_cpu_us(agent, others, tick))
        for column, what in ((0, "tick"), (1, "less simulated MCU")):
            h = [sample[column] for sample in hot]
            c = [sample[column] for sample in cadenced]
            print(f"{what:20s} hot p50 {_q(h, 0.5):7.1f} µs p99 {_q(h, 0.99):7.1f} µs; once "
                  f"per {PERIOD_S * 1e3:g} ms p50 {_q(c, 0.5):7.1f} µs p99 "
                  f"{_q(c, 0.99):7.1f} µs")  # fmt: skip
        if args.profile:
            profile = cProfile.Profile()
            profile.enable()
            for _ in range(args.rounds):
                tick += 1
                _feed(agent, others, tick)
                agent.tick(None)
            profile.disable()
            pstats.Stats(profile).sort_stats("cumulative").print_stats(45)


if __name__ == "__main__":
    main()
