"""`robot-agent --config robot.toml`: the process on each robot (the composition root).

`robot-agent check --config …` and `robot-agent calibrate --config …` are a new robot's
bring-up tools beside it (`robot_agent.bringup.cli`). The agent itself opens the motor
controller named in the config (its wheels stopped), then the Zenoh session (waiting for
the router if it is not up yet), fetches the mission and the fleet status, and runs the
loop until SIGINT or SIGTERM: then the wheels are stopped, the session closed, and the
process exits 0.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from fleet.cli_args import path_arg
from fleet.errors import FleetError, StoppedEarly, dump_stacks_on_sigusr1
from fleet.signals import stop_on_signals
from robot_agent.say import write_line

if TYPE_CHECKING:
    import threading
    from pathlib import Path

    from fleet.bus import FleetBus
    from robot_agent.agent import RobotAgent
    from robot_agent.config import RobotAgentConfig

# Taken before the heavy imports (numpy, zenoh, pydantic models): start-up time counts them.
_STARTED_S = time.monotonic()


def _run_profiled(agent: RobotAgent, stop: threading.Event, path: Path) -> None:
    import cProfile

    # the thread's CPU time, not the wall clock: with more agents than cores, a wall-clock
    # profile charges each function with the time its process waited for a core
    profiler = cProfile.Profile(time.thread_time)
    profiler.enable()
    try:
        agent.run(stop)
    finally:
        profiler.disable()
        profiler.dump_stats(path)


def add_sim_time_argument(parser: argparse.ArgumentParser) -> None:
    """`--sim-time`, for one agent and for an agent host alike."""
    parser.add_argument(
        "--sim-time", action="store_true",
        help="follow the simulation's lockstep clock (sim/clock) instead of the wall clock",
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    from fleet.zenoh_config import add_zenoh_arguments

    parser = argparse.ArgumentParser(
        prog="robot-agent",
        description="Run one robot of the fleet: EKF, control law, wheels, over Zenoh. "
        "See docs/deploy.md for the configuration file. A new robot's bring-up: "
        "`robot-agent check --config FILE` (its wiring) and `robot-agent calibrate --config "
        "FILE` (its odometry and gyro); see docs/bring-up.md.",
    )
    parser.add_argument("--config", type=path_arg, required=True, help="the robot's TOML file")
    add_sim_time_argument(parser)
    parser.add_argument(
        "--sim-clock-offset-s", type=float, default=0.0, metavar="S",
        help="simulation: this robot's wall clock runs S ahead of the machine's (negative: "
        "behind), as an unsynchronised robot's would; the agent finds and corrects it",
    )  # fmt: skip
    parser.add_argument(
        "--stats-out", type=path_arg, metavar="FILE",
        help="on exit, write tick times, jitter, target ages and memory as JSON (benchmarks)",
    )  # fmt: skip
    parser.add_argument(
        "--profile-out", type=path_arg, metavar="FILE",
        help="profile the loop's thread (cProfile; it runs slower) and write the stats "
        "there on exit: `python -m pstats FILE`",
    )  # fmt: skip
    add_zenoh_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("check", "calibrate"):
        from robot_agent.bringup.cli import main as bringup_main

        return bringup_main(argv)
    if argv and argv[0] == "host":
        from robot_agent.host import main as host_main

        return host_main(argv[1:])
    args = build_parser().parse_args(argv)
    dump_stacks_on_sigusr1()
    try:
        return run(args)
    except FleetError as err:
        print(f"robot-agent: error: {err}", file=sys.stderr)
        return 2
    except StoppedEarly as stopped:  # the wheels were stopped on the way out
        print(f"robot-agent: {stopped}", file=sys.stderr)
        return 0
    except KeyboardInterrupt:
        return 0


def run(args: argparse.Namespace) -> int:
    from fleet.output import output_file
    from robot_agent.config import load_robot_config

    config = load_robot_config(args.config)
    for path, flag in ((args.stats_out, "--stats-out"), (args.profile_out, "--profile-out")):
        if path is not None:
            output_file(path, flag)
    check_clock_args(args)
    bus = robot_bus(args, config)
    return run_agent(args, config, bus, stop_on_signals(), args.stats_out, args.profile_out)


def check_clock_args(args: argparse.Namespace) -> None:
    if args.sim_time and args.sim_clock_offset_s:
        raise FleetError("--sim-clock-offset-s shifts the wall clock: not with --sim-time")
    if not math.isfinite(args.sim_clock_offset_s):
        raise FleetError("--sim-clock-offset-s must be a finite number of seconds")


def run_agent(
    args: argparse.Namespace, config: RobotAgentConfig, bus: FleetBus, stop: threading.Event,
    stats_out: Path | None, profile_out: Path | None, process_agents: int = 1,
    connected: Callable[[], None] | None = None,
) -> int:  # fmt: skip
    """One robot's agent until `stop`: its motor controller, its session (`bus`, opened
    here and closed on the way out), its loop; `process_agents` is how many agents the
    process runs (an agent host's), whose CPU and memory its figures share. `connected`
    is called once the agent is connected, before its loop (default: keep the startup
    objects out of later garbage collections, which an agent host does once for all)."""
    from firmware_bridge.motor import open_motor_controller
    from fleet.pacing import freeze_startup_objects
    from fleet.router_link import RouterLink
    from robot_agent.agent import AgentClock, RobotAgent

    fleet_id = bus.keys.fleet_id
    agent: RobotAgent | None = None
    motor = None
    try:
        clock = AgentClock(args.sim_time, offset_s=args.sim_clock_offset_s)
        # A simulated motor controller runs on the agent's clock (simulated in lockstep).
        motor = open_motor_controller(
            config.motor_controller, clock=clock.motor_s, wiring=config.wiring.flags()
        )
        agent = RobotAgent(config, bus, motor, clock)
        agent.stats.process_start_s = _STARTED_S
        if not args.sim_time:
            agent.open_motor()  # wheels stopped before anything else
        write_line(f"robot-agent {config.robot_id}: waiting for the router")
        bus.open(stop)  # stopped first: StoppedEarly, the wheels stopped below, exit 0
        if args.sim_time:
            _set_loop_scheduler(config, sim_time=True)  # says it is not applied, at once
        agent.connect(stop)
        write_line(f"robot-agent {config.robot_id}: connected to fleet {fleet_id}")
        # the router lost and regained, with times (said from Zenoh's thread, via `say`)
        link = RouterLink(bus.router_endpoints(), agent.say)

        def router_changed(linked: bool, agent: RobotAgent = agent) -> None:
            link.changed(linked)
            agent.router_changed(linked)  # and asks for what it may have missed

        bus.watch_router(router_changed)
        if not args.sim_time:
            # after connect: the session's and the subscriptions' threads exist by now,
            # and a thread made later by this one would inherit its policy
            _set_loop_scheduler(config, sim_time=False)
        (connected or freeze_startup_objects)()
        if profile_out is None:
            agent.run(stop)
        else:
            _run_profiled(agent, stop, profile_out)
    finally:
        # the session is closed whatever failed before: an open one keeps Zenoh's threads,
        # and with them the process, alive after the error
        try:
            if agent is not None:
                agent.shutdown()
                if stats_out is not None:
                    try:
                        agent.stats.write(
                            stats_out,
                            agent.ticks,
                            agent.deadline_misses,
                            bus.received,
                            bus.received_bytes,
                            process_agents,
                        )
                    except OSError as err:  # a full disk: said, and the session still closed
                        sys.stderr.write(
                            f"robot-agent {config.robot_id}: cannot write its figures to "
                            f"{stats_out}: {err}\n"
                        )
            elif motor is not None:
                motor.close()
        finally:
            bus.close()
    return 0


def robot_bus(
    args: argparse.Namespace, config: RobotAgentConfig, config_path: Path | None = None
) -> FleetBus:
    """The robot's Zenoh session (not opened): the file's [zenoh] under the flags'."""
    from fleet.bus import FleetBus
    from fleet.zenoh_config import client_config

    zc = config.zenoh
    try:
        zenoh_config = client_config(
            args.profile or zc.profile, args.connect or zc.connect, args.certs or zc.certs,
            config.robot_id, args.zenoh_config or zc.config_file,
        )  # fmt: skip
        # building it checks a file's own settings
        return FleetBus(zenoh_config, args.fleet_id or config.fleet_id)
    except FleetError as err:  # a flag's name in it is a [zenoh] key in the file as well
        raise FleetError(
            f"{config_path or args.config}: {err} "
            "(in the file: [zenoh] connect, certs, config_file)"
        ) from None


def _set_loop_scheduler(config: RobotAgentConfig, sim_time: bool) -> None:
    """The calling thread (the loop's) under SCHED_FIFO if the configuration asks, and say
    what it got. Not under --sim-time: lockstep waits on the others' messages, not on the
    wall clock, and its motor controller opens in the loop, whose threads would inherit
    the policy."""
    from fleet.pacing import run_thread_realtime

    priority = config.loop.realtime_priority
    if priority is None:
        return
    said = f"robot-agent {config.robot_id}: loop"
    if sim_time:
        write_line(f"{said} on the normal scheduler: realtime_priority is for wall-clock "
                   "time, not --sim-time")  # fmt: skip
        return
    why_not = run_thread_realtime(priority)
    if why_not is None:
        write_line(f"{said} at SCHED_FIFO priority {priority}")
    else:
        write_line(f"{said} on the normal scheduler: SCHED_FIFO priority {priority} {why_not}")


if __name__ == "__main__":
    sys.exit(main())
