"""`ground-station target`: publish the target state, from a motion model or relayed fixes."""

from __future__ import annotations

import argparse
import time

from fleet.cli_args import feed_key, unix_time_s
from fleet.errors import FleetError
from fleet.signals import stop_on_signals
from fleet.zenoh_config import add_zenoh_arguments
from ground_station.cli.common import add_stamp_window, client


def cmd_target(args: argparse.Namespace) -> int:
    from fleet.messages import Mission
    from fleet.mission import load_mission
    from fleet.pacing import freeze_startup_objects
    from ground_station.station import GroundStation

    stop = stop_on_signals()
    with client(args).open(stop, who="ground-station target") as bus:
        if args.mission:
            t0_s = args.t0_s if args.t0_s is not None else time.time()
            mission = load_mission(args.mission, t0_s)
        else:
            answers, _ = bus.query(bus.keys.mission, Mission)
            mission = answers[0] if answers else None
        if mission is None and not args.relay:
            raise FleetError("no mission to take the target's motion from: give --mission FILE")
        station = GroundStation(
            bus, mission, relay_fixes=args.relay, fix_key=args.relay,
            stamp_window_s=args.stamp_window_s,
        )  # fmt: skip
        station.connect_target_only()
        source = (
            f"relaying the PositionFix messages on {args.relay}" if args.relay
            else f"from mission {mission.mission_id if mission else ''}'s motion model"
        )  # fmt: skip
        print(f"ground-station target: publishing on {bus.keys.target}, {source}", flush=True)
        freeze_startup_objects()
        station.run(stop)
    return 0


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    target = sub.add_parser("target", help="publish the target state")
    target.add_argument("--mission", help="take the motion model from this mission file")
    target.add_argument(
        "--from", dest="relay", metavar="KEY", type=feed_key,
        help="relay PositionFix messages from KEY, with a velocity filter",
    )  # fmt: skip
    target.add_argument("--t0-s", type=unix_time_s, help="time 0 of the motion model (default now)")
    add_stamp_window(target)
    target.set_defaults(func=cmd_target)
    add_zenoh_arguments(target)
    return target
