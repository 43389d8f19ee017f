"""`ground-station monitor`: the live fleet table (with --operator, the operator's keys)."""

from __future__ import annotations

import argparse

from fleet.cli_args import positive_of
from fleet.signals import stop_on_signals
from fleet.zenoh_config import add_zenoh_arguments
from ground_station.cli.common import client


def cmd_monitor(args: argparse.Namespace) -> int:
    from ground_station.monitor import run_monitor

    stop = stop_on_signals()
    identity = "ground" if args.operator else "monitor"  # the operator's keys command
    with client(args, identity).open(stop, who="ground-station monitor") as bus:
        run_monitor(bus, stop, once_after_s=args.once, operator=args.operator)
    return 0


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    monitor = sub.add_parser("monitor", help="live fleet table")
    monitor.add_argument(
        "--once",
        type=positive_of("time in s"),
        metavar="S",
        help="print the table once after S seconds and exit",
    )
    monitor.add_argument(
        "--operator", action="store_true",
        help="the operator's keys send (e e-stop, c clear, s start, x stop; clear and start "
        "ask first); presents the ground identity under the secure profile",
    )  # fmt: skip
    monitor.set_defaults(func=cmd_monitor)
    add_zenoh_arguments(monitor)
    return monitor
