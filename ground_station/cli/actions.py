"""`ground-station estop|clear|start|stop [--robot ID]`: one command to the fleet; `start` is
refused while an e-stop holds a robot; an e-stop is repeated until every live robot shows
it (`fleet.estop_delivery`)."""

from __future__ import annotations

import argparse
import time
from typing import Any

from fleet import defaults
from fleet.cli_args import non_negative_of
from fleet.errors import FleetError
from fleet.zenoh_config import add_zenoh_arguments
from ground_station.cli.common import add_router_wait, one_shot_client


def cmd_action(args: argparse.Namespace) -> int:
    from ground_station.commands import send_command

    if args.robot is not None:
        from fleet.keys import check_id

        check_id(args.robot)
    with one_shot_client(args, f"{args.action} NOT sent") as bus:
        if args.action == "estop" and args.confirm_s > 0:
            from fleet.estop_delivery import deliver_estop

            delivery = deliver_estop(bus, args.robot, args.confirm_s)
            print(delivery.report(args.confirm_s))
            return 0 if delivery.delivered else 1
        if args.action == "start":
            _refuse_start_if_latched(bus, args.robot)
        command = send_command(bus, args.action, args.robot, seq=0)
    print(f"{command.action} sent to {args.robot or 'every robot'}")
    return 0


def _refuse_start_if_latched(bus: Any, robot_id: str | None) -> None:
    """Hear the robots for a moment, ask the fleet status; FleetError (`start` NOT sent)
    if an e-stop holds a robot it is for."""
    from fleet.messages import FleetStatus, RobotState
    from ground_station.latch import refuse_start_if_latched

    states = bus.subscribe_queue(bus.keys.robot_states, RobotState, 4096)
    statuses, _ = bus.query(bus.keys.status, FleetStatus)
    time.sleep(defaults.START_CHECK_LISTEN_S)  # a few of every robot's states
    heard = [state for _key, state in states.drain()]
    try:
        refuse_start_if_latched(heard, statuses[0] if statuses else None, robot_id)
    except FleetError as err:
        raise FleetError(f"start NOT sent: {err}") from None


def add_parsers(sub: argparse._SubParsersAction) -> list[argparse.ArgumentParser]:
    parsers = []
    for action, text in (
        ("estop", "e-stop: every robot (or one) stops and stays stopped until clear"),
        ("clear", "release an e-stop (robots go idle)"),
        ("start", "start the formation"),
        ("stop", "stop the formation (wheels at zero)"),
    ):
        command = sub.add_parser(action, help=text)
        command.add_argument("--robot", metavar="ID", help="only this robot")
        if action == "estop":
            confirm_s = defaults.ESTOP_CONFIRM_S
            command.add_argument(
                "--confirm-s", type=non_negative_of("time in s"), default=confirm_s, metavar="S",
                help="repeat the e-stop until every live robot's state shows it, for at most "
                f"S, and name those that do not (exit 1); 0: send once (default {confirm_s:g})",
            )  # fmt: skip
        add_router_wait(command)
        command.set_defaults(func=cmd_action, action=action)
        add_zenoh_arguments(command)
        parsers.append(command)
    return parsers
