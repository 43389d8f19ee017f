"""`ground-station mission push FILE`: hand a mission to the running ground station; the
warnings of a mission that cannot settle, said before it runs."""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING

from fleet import defaults
from fleet.cli_args import unix_time_s
from fleet.errors import FleetError, warn
from fleet.zenoh_config import add_zenoh_arguments
from ground_station.cli.common import add_router_wait, one_shot_client

if TYPE_CHECKING:
    from fleet.messages import Mission


def warn_of(mission: Mission | None) -> None:
    """What in a valid mission keeps its formation from settling, said before it runs."""
    from fleet.settling import formation_warnings

    if mission is not None:
        warn("ground-station", formation_warnings(
            mission.formation, mission.control, mission.target, mission.obstacles
        ))  # fmt: skip


def cmd_mission_push(args: argparse.Namespace) -> int:
    from fleet.messages import Mission, encode
    from fleet.mission import load_mission

    t0_s = args.t0_s if args.t0_s is not None else time.time() + defaults.MISSION_LEAD_S
    mission = load_mission(args.file, t0_s)
    warn_of(mission)
    with one_shot_client(args, f"mission {mission.mission_id} NOT pushed") as bus:
        answers, errors = bus.query(bus.keys.mission_push, Mission, payload=encode(mission))
    if errors:
        raise FleetError(f"the ground station refused the mission: {'; '.join(errors)}")
    if not answers:
        raise FleetError("no ground station answered (is `ground-station run` up?)")
    print(f"mission {mission.mission_id}: accepted, {len(mission.ring)} robots")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    mission = sub.add_parser("mission", help="hand a mission to the running ground station")
    mission_sub = mission.add_subparsers(dest="mission_command", required=True, metavar="ACTION")
    push = mission_sub.add_parser("push", help="push a mission TOML or a scenario file")
    push.add_argument("file", help="the mission or scenario file (or a built-in name)")
    push.add_argument(
        "--t0-s", type=unix_time_s, help="when formation time starts (default: now + 1 s)"
    )
    add_router_wait(push)
    push.set_defaults(func=cmd_mission_push)
    add_zenoh_arguments(push)
    return mission
