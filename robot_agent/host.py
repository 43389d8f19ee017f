"""`robot-agent host --config A.toml --config B.toml …`: several robots' agents in one
process, a simulation option for large fleets on one machine.

Each agent is what `robot-agent --config` runs, whole: its own motor controller, its
own Zenoh session, its own loop on a thread of its own; only the interpreter is shared.
A fleet of many agents costs less this way than one process each: the agents' loops
share one copy of the code, warm in the caches, and Zenoh's threads are those of one
runtime, not one set per robot. A robot's computer runs one agent, so the default (and
every deployment) stays one process per robot.

What the process does, it does to all its agents: SIGINT or SIGTERM stops them all, and
one agent that fails stops the others (the process exits 2). So a robot that must stop
or freeze alone (a scenario's dropout) runs in a process of its own.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Sequence

from fleet.cli_args import path_arg
from fleet.errors import FleetError, StoppedEarly


def build_parser() -> argparse.ArgumentParser:
    from fleet.zenoh_config import add_zenoh_arguments
    from robot_agent.cli import add_sim_time_argument

    parser = argparse.ArgumentParser(
        prog="robot-agent host",
        description="Run several robots' agents in one process (simulation): each with its "
        "own motor controller, Zenoh session and loop, as `robot-agent --config` runs one.",
    )
    parser.add_argument(
        "--config", type=path_arg, action="append", required=True,
        help="a robot's TOML file (repeat: one per robot)",
    )  # fmt: skip
    add_sim_time_argument(parser)
    parser.add_argument(
        "--stats-dir", type=path_arg, metavar="DIR",
        help="on exit, write each agent's figures to DIR/<robot>.stats.json (its CPU time "
        "and memory: its even share of the process's)",
    )  # fmt: skip
    parser.add_argument(
        "--profile-dir", type=path_arg, metavar="DIR",
        help="profile each agent's loop (cProfile) to DIR/<robot>.prof",
    )  # fmt: skip
    add_zenoh_arguments(parser)
    return parser


def main(argv: Sequence[str]) -> int:
    from fleet.errors import dump_stacks_on_sigusr1

    args = build_parser().parse_args(argv)
    args.sim_clock_offset_s = 0.0  # one process: one wall clock
    dump_stacks_on_sigusr1()
    try:
        return run(args)
    except FleetError as err:
        print(f"robot-agent host: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


def run(args: argparse.Namespace) -> int:
    from fleet.output import output_folder
    from fleet.pacing import freeze_startup_objects
    from fleet.signals import stop_on_signals
    from robot_agent.cli import robot_bus, run_agent
    from robot_agent.config import load_robot_config

    configs = [(path, load_robot_config(path)) for path in args.config]
    ids = [config.robot_id for _, config in configs]
    repeated = sorted({robot_id for robot_id in ids if ids.count(robot_id) > 1})
    if repeated:
        raise FleetError(f"robot ids given more than once: {', '.join(repeated)}")
    for folder in (args.stats_dir, args.profile_dir):
        if folder is not None:
            output_folder(folder)
    if args.profile_dir is not None and len(configs) > 1 and sys.version_info >= (3, 12):
        # from 3.12 cProfile is built on sys.monitoring, one profiler a process
        raise FleetError(
            "--profile-dir profiles each agent's thread, which needs Python 3.11 in a host "
            "of several agents: on this Python, profile agents one to a process"
        )
    # every session built (a file's own settings checked) before any agent starts
    buses = [robot_bus(args, config, path) for path, config in configs]
    stop = stop_on_signals()
    failures: dict[str, str] = {}
    lock = threading.Lock()
    not_connected = len(configs)

    def connected() -> None:
        """Once every agent is connected (the last one calls it), the startup objects
        are kept out of later collections, once for the process: a freeze moves every
        object alive into the permanent generation, the other agents' too."""
        nonlocal not_connected
        with lock:
            not_connected -= 1
            last = not_connected == 0
        if last:
            freeze_startup_objects()

    def one(config_index: int) -> None:
        _, config = configs[config_index]
        robot_id = config.robot_id
        stats = None if args.stats_dir is None else args.stats_dir / f"{robot_id}.stats.json"
        profile = None if args.profile_dir is None else args.profile_dir / f"{robot_id}.prof"
        try:
            run_agent(
                args, config, buses[config_index], stop, stats, profile, len(configs), connected
            )
        except StoppedEarly:
            pass  # stopped while waiting for the router: the wheels were stopped
        except Exception as err:  # one agent's failure: said, and the others stop
            failures[robot_id] = str(err) if isinstance(err, FleetError) else repr(err)
            sys.stderr.write(f"robot-agent {robot_id}: error: {err}\n")  # one write a line
            stop.set()

    threads = [
        threading.Thread(target=one, args=(k,), name=f"agent-{config.robot_id}")
        for k, (_, config) in enumerate(configs)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        while thread.is_alive():  # with a timeout, so the main thread takes the signals
            thread.join(0.5)
    if failures:
        said = "; ".join(f"{robot_id}: {why}" for robot_id, why in failures.items())
        raise FleetError(f"agents failed: {said}")
    return 0
