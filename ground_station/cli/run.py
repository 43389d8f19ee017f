"""`ground-station run MISSION`: the long-running ground station, hosting the router in the
local profile, recording and serving the view when asked."""

from __future__ import annotations

import argparse
import time
from typing import Any

from fleet import defaults
from fleet.cli_args import path_arg, positive_of, unix_time_s
from fleet.errors import FleetError
from fleet.signals import stop_on_signals
from fleet.zenoh_config import add_zenoh_arguments
from ground_station.cli.common import add_stamp_window, fleet_id_of
from ground_station.cli.mission import warn_of
from ground_station.cli.view_setup import add_view_arguments, start_view, view_settings


def _secure_router(args: argparse.Namespace, profile: str, mission: Any) -> dict[str, Any]:
    """A hosted router under the secure profile: TLS with the fleet's certificates and the
    access-control policy for the mission's robots."""
    if profile != "secure":
        return {}
    from fleet.access_control import access_policy
    from fleet.zenoh_config import CertPaths

    if args.certs is None or mission is None:
        raise FleetError("a secure ground station hosting the router needs --certs and a mission")
    certs = CertPaths(args.certs)  # its files checked by router_config_dict
    return {"certs": certs, "access_control": access_policy(fleet_id_of(args), mission.ring)}


def cmd_run(args: argparse.Namespace) -> int:
    from fleet.bus import FleetBus
    from fleet.mission import load_mission
    from fleet.pacing import freeze_startup_objects
    from fleet.zenoh_config import client_config_from_args, router_config_dict
    from ground_station.recorder import start_recording
    from ground_station.station import GroundStation

    settings = view_settings(args, args.record is not None)
    t0_s = args.t0_s if args.t0_s is not None else time.time() + defaults.MISSION_LEAD_S
    mission = load_mission(args.mission, t0_s) if args.mission else None
    warn_of(mission)
    if not args.no_roster:
        from fleet.roster import roster_rate_problem

        state_timeout_s = mission.state_timeout_s if mission else defaults.STATE_TIMEOUT_S
        problem = roster_rate_problem(args.roster_hz, state_timeout_s)
        if problem is not None:
            raise FleetError(f"--roster-hz {args.roster_hz:g}: {problem}")
    profile = args.profile or "local"
    host_router = args.router if args.router is not None else profile == "local"
    if args.listen and not host_router:
        raise FleetError(
            "--listen is where a hosted router listens: without one (--no-router, or the "
            "wlan profile) give the router's endpoint with --connect"
        )
    if host_router:
        listen = args.listen or args.connect or [defaults.ZENOH_LOCAL_ROUTER]
        config: Any = router_config_dict(listen, **_secure_router(args, profile, mission))
    else:
        config = client_config_from_args(args)
    stop = stop_on_signals()
    bus = FleetBus(config, fleet_id_of(args))
    recorder = view = None
    with bus.open(stop, who="ground-station run"):
        if host_router:
            from fleet.listeners import bound_endpoints

            listening = bound_endpoints(bus.session, config["listen"]["endpoints"])
            print(f"router: {' '.join(listening)}", flush=True)
        try:
            if args.record:
                recorder = start_recording(bus, args.record, sim_time=args.sim_time)
            station = GroundStation(
                bus, mission, start=args.start, sim_time=args.sim_time,
                relay_fixes=args.relay_fixes, publish_target=not args.no_target,
                stamp_window_s=args.stamp_window_s,
                roster_hz=None if args.no_roster else args.roster_hz,
            )  # fmt: skip
            station.connect()
            if settings is not None:
                view = start_view(settings, bus, stop, recorder)
            print(f"ground-station: ready (fleet {bus.keys.fleet_id})", flush=True)
            freeze_startup_objects()
            station.run(stop)
        finally:
            stop.set()  # the view's loop ends with the station, whatever ended it
            if view is not None:
                view.close()
            if recorder is not None:
                recorder.close()
    return 0


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    run = sub.add_parser("run", help="the long-running ground station")
    run.add_argument("mission", nargs="?", help="a mission or scenario file, or a built-in name")
    run.add_argument(
        "--router", action=argparse.BooleanOptionalAction, default=None,
        help="host the Zenoh router in this process (default: yes in the local profile)",
    )  # fmt: skip
    run.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="the hosted router's endpoint"
    )
    run.add_argument("--record", type=path_arg, metavar="OUT.mcap", help="also record the fleet")
    run.add_argument("--start", action="store_true", help="tell the fleet to run at once")
    run.add_argument(
        "--sim-time", action="store_true", help="follow the simulation's lockstep clock"
    )
    run.add_argument(
        "--t0-s", type=unix_time_s, help="when formation time starts (default: now + 1 s)"
    )
    run.add_argument(
        "--relay-fixes", action="store_true",
        help="publish the target from PositionFix messages on ground/target_fix",
    )  # fmt: skip
    run.add_argument(
        "--no-target", action="store_true", help="publish no target (`target` does it)"
    )
    run.add_argument(
        "--roster-hz", type=positive_of("rate in Hz", defaults.MAX_RATE_HZ),
        default=defaults.ROSTER_HZ,
        help="how often the roster goes out: every agent hears it, and at full rate only "
        f"the robots near it (default {defaults.ROSTER_HZ:g})",
    )  # fmt: skip
    run.add_argument(
        "--no-roster", action="store_true",
        help="publish no roster: every agent hears every robot's state at full rate",
    )  # fmt: skip
    add_stamp_window(run)
    run.add_argument("--view", action="store_true", help="serve the live Foxglove view too")
    add_view_arguments(run)
    run.set_defaults(func=cmd_run)
    add_zenoh_arguments(run)
    return run
