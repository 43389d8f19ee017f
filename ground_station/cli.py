"""`ground-station`: the operator's command (the ground side's composition root).

ground-station router                 a Zenoh router in its own process
ground-station run MISSION            the long-running ground station (router in-process
                                      with --router, the default in the local profile)
ground-station mission push FILE      hand a mission to the running ground station
ground-station target                 publish the target (a motion model, or --from KEY)
ground-station monitor                live fleet table
ground-station view                   the live Foxglove view (with --view on run, too)
ground-station estop|clear|start|stop [--robot ID]
ground-station record OUT.mcap        every fleet key to MCAP
ground-station plot RUN.mcap          the paper's six panels from a recording
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fleet import defaults
from fleet.cli_args import (
    add_view_backlog,
    feed_key,
    fleet_id,
    path_arg,
    positive,
    positive_of,
    unix_time_s,
)
from fleet.errors import FleetError, run_command, warn
from fleet.signals import stop_on_signals
from fleet.zenoh_config import add_zenoh_arguments

if TYPE_CHECKING:
    from fleet.messages import Mission


def _fleet_id(args: argparse.Namespace) -> str:
    return args.fleet_id or defaults.FLEET_ID


def _client(args: argparse.Namespace, identity: str = "ground") -> Any:
    """The command's session; under the secure profile it shows `identity`'s certificate."""
    from fleet.bus import FleetBus
    from fleet.zenoh_config import client_config_from_args

    return FleetBus(client_config_from_args(args, identity), _fleet_id(args))


def _one_shot_client(args: argparse.Namespace, not_done: str) -> Any:
    """The session of a command that sends once: if no router answers in `--wait-s`,
    FleetError saying `not_done` (what did not happen)."""
    try:
        return _client(args).open(timeout_s=args.wait_s)
    except FleetError as err:
        raise FleetError(f"{not_done}: {err}") from None


def _add_router_wait(parser: argparse.ArgumentParser) -> None:
    wait_s = defaults.ONE_SHOT_ROUTER_WAIT_S
    parser.add_argument(
        "--wait-s", type=positive_of("time in s"), default=wait_s, metavar="S",
        help=f"give up, sending nothing, if no router answers within S (default {wait_s:g})",
    )  # fmt: skip


# --- router ------------------------------------------------------------------------------
def cmd_router(args: argparse.Namespace) -> int:
    import zenoh

    from fleet.zenoh_config import CertPaths, router_config_dict, to_zenoh

    listen = args.listen or [defaults.ZENOH_LOCAL_ROUTER]
    certs = policy = None
    if args.certs is not None:
        certs = CertPaths(args.certs)
        certs.check("router")
        if args.connect:
            # the link would show no certificate and the policy names no router: it would
            # either pass nothing or let the other router's clients in unchecked
            raise FleetError(
                "--connect cannot link a TLS router (--certs) yet: the link presents no "
                "certificate and the fleet's policy has no subject for a router; run one "
                "TLS router for the fleet"
            )
    if args.robots is not None:
        from fleet.access_control import access_policy

        if certs is None or not args.fleet_id:
            raise FleetError("--robots needs --certs DIR and --fleet-id ID")
        if args.no_access_control:
            raise FleetError("--robots is the access policy: it cannot go with --no-access-control")
        policy = access_policy(args.fleet_id, args.robots)
    elif certs is not None and not args.no_access_control:
        # mutual TLS proves who a client is, not what it may do: without a policy every
        # certified client (the monitor, any robot) may do anything in every fleet
        raise FleetError(
            "a TLS router without an access policy lets every certified client do anything "
            "(a robot could set the target, the monitor push a mission): give --fleet-id ID "
            "--robots r1,r2,… for the fleet's policy, or say --no-access-control"
        )
    elif certs is None and args.no_access_control:
        raise FleetError("--no-access-control is for a TLS router (--certs DIR)")
    stop = stop_on_signals()
    try:
        config = router_config_dict(
            listen, certs=certs, access_control=policy, connect=args.connect
        )
        session = zenoh.open(to_zenoh(config))
    except FleetError:
        raise
    except Exception as err:
        from fleet.zenoh_errors import listen_error

        raise FleetError(listen_error(err, listen)) from None
    with session:
        from fleet.listeners import bound_endpoints

        print(f"router: {' '.join(bound_endpoints(session, listen))}", flush=True)
        stop.wait()
    return 0


def _secure_router(args: argparse.Namespace, profile: str, mission: Any) -> dict[str, Any]:
    """A hosted router under the secure profile: TLS with the fleet's certificates and the
    access-control policy for the mission's robots."""
    if profile != "secure":
        return {}
    from fleet.access_control import access_policy
    from fleet.zenoh_config import CertPaths

    if args.certs is None or mission is None:
        raise FleetError("a secure ground station hosting the router needs --certs and a mission")
    certs = CertPaths(args.certs)
    certs.check("router")
    return {"certs": certs, "access_control": access_policy(_fleet_id(args), mission.ring)}


# --- run ---------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace) -> int:
    from fleet.bus import FleetBus
    from fleet.mission import load_mission
    from fleet.pacing import freeze_startup_objects
    from fleet.zenoh_config import client_config_from_args, router_config_dict
    from ground_station.recorder import start_recording
    from ground_station.station import GroundStation

    view_settings = _view_settings(args, args.record is not None)
    t0_s = args.t0_s if args.t0_s is not None else time.time() + defaults.MISSION_LEAD_S
    mission = load_mission(args.mission, t0_s) if args.mission else None
    _warn_of(mission)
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
    bus = FleetBus(config, _fleet_id(args))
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
            )  # fmt: skip
            station.connect()
            if view_settings is not None:
                view = _start_view(view_settings, bus, stop, recorder)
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


# --- view --------------------------------------------------------------------------------
def _require_view() -> None:
    """Before any session opens: the view's dependency is an extra a robot does not have."""
    from fleet.extras import require

    require("foxglove", "the view")


@dataclass(frozen=True)
class _ViewSettings:
    host: str
    port: int
    view_hz: float
    backlog_messages: int
    tls: Any  # ViewTls | None
    serve: bool  # live; else only into the recording
    operator_secret: Any = None  # OperatorSecret | None: served with its services
    secret_is_new: bool = False  # made now: shown once


def _view_settings(args: argparse.Namespace, recording: bool) -> _ViewSettings | None:
    """The view a command runs, checked before any session opens: served with --view,
    and written into the recording whenever it records and the view extra is there (a
    recording then opens in Foxglove like the live view). None: no view."""
    from fleet.extras import installed

    if args.view:
        _require_view()
    elif not (recording and installed("foxglove")):
        return None
    from ground_station.view import ViewTls, parse_listen, services_allowed

    host, port = parse_listen(args.view_listen)
    if (args.view_tls_cert is None) != (args.view_tls_key is None):
        raise FleetError("--view-tls-cert and --view-tls-key go together")
    tls = None
    if args.view_tls_cert is not None:
        tls = ViewTls.load(args.view_tls_cert, args.view_tls_key)
    secret, secret_is_new = None, False
    if args.view and services_allowed(host, tls is not None):
        from ground_station.operator_secret import default_path, load_or_make

        path = args.operator_secret or default_path(getattr(args, "certs", None))
        secret, secret_is_new = load_or_make(path)
    return _ViewSettings(
        host, port, args.view_hz, args.view_backlog, tls, serve=bool(args.view),
        operator_secret=secret, secret_is_new=secret_is_new,
    )  # fmt: skip


def _start_view(
    settings: _ViewSettings, bus: Any, stop: threading.Event, recording: Any = None
) -> Any:
    """The Foxglove view on `bus`, its loop in a thread of its own (`close()` it): served
    live, and/or written into `recording` next to the raw keys (the same frames)."""
    from ground_station.view import FleetView, app_url, start_view_thread

    view = FleetView(
        bus, host=settings.host, port=settings.port, view_hz=settings.view_hz,
        tls=settings.tls, serve=settings.serve, backlog_messages=settings.backlog_messages,
        recorder=recording.recorder if recording is not None else None,
        operator_secret=settings.operator_secret,
    )  # fmt: skip
    if view.server is not None:
        print(f"view: {view.url}", flush=True)
        print(f"view app: {app_url(view.url)}", flush=True)
        secret = settings.operator_secret
        if not view.services_offered:
            print("view: operator services off (not on loopback, and no --view-tls-cert)",
                  flush=True)  # fmt: skip
        elif settings.secret_is_new and sys.stdout.isatty():
            print(f"view: operator secret for clear, start and stop (new, shown once): "
                  f"{secret.value} (kept in {secret.path})", flush=True)  # fmt: skip
        elif settings.secret_is_new:  # into a log or a pipe: never the secret itself
            print(f"view: operator secret for clear, start and stop: new, in {secret.path} "
                  "(readable by you alone: cat it)", flush=True)  # fmt: skip
        else:
            print(f"view: operator secret for clear, start and stop: in {secret.path}",
                  flush=True)  # fmt: skip
    start_view_thread(view, stop)
    return view


def cmd_view(args: argparse.Namespace) -> int:
    from fleet.pacing import freeze_startup_objects

    _require_view()
    if args.recording is not None:
        return _replay(args)
    settings = _view_settings(args, recording=False)  # served: the parser sets `view`
    assert settings is not None
    stop = stop_on_signals()
    with _client(args).open(stop, who="ground-station view") as bus:
        view = _start_view(settings, bus, stop)
        freeze_startup_objects()
        try:
            stop.wait()
        finally:
            view.close()
    return 0


def _replay(args: argparse.Namespace) -> int:
    from ground_station.view import app_url, parse_listen, ws_url
    from ground_station.view_replay import Replay

    host, port = parse_listen(args.view_listen)
    stop = stop_on_signals()
    replay = Replay(
        args.recording, host, port, speed=args.speed, backlog_messages=args.view_backlog
    )
    try:
        url = ws_url(host, replay.server.port)
        print(f"view: {url}", flush=True)
        print(f"view app: {app_url(url)}", flush=True)
        if not replay.from_summary:
            print(f"replay: {args.recording} has no summary (its recorder was killed?): "
                  "played in file order, up to where it ends", flush=True)  # fmt: skip
        print(f"replay: {replay.messages} messages; playing when a viewer subscribes",
              flush=True)  # fmt: skip
        if replay.play(stop):
            more = "" if args.exit_at_end else "; Ctrl-C to stop serving"
            print(f"replay: done ({replay.played} messages){more}", flush=True)
            if not args.exit_at_end:
                stop.wait()
    finally:
        replay.close()
    return 0


# --- mission push ------------------------------------------------------------------------
def _warn_of(mission: Mission | None) -> None:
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
    _warn_of(mission)
    with _one_shot_client(args, f"mission {mission.mission_id} NOT pushed") as bus:
        answers, errors = bus.query(bus.keys.mission_push, Mission, payload=encode(mission))
    if errors:
        raise FleetError(f"the ground station refused the mission: {'; '.join(errors)}")
    if not answers:
        raise FleetError("no ground station answered (is `ground-station run` up?)")
    print(f"mission {mission.mission_id}: accepted, {len(mission.ring)} robots")
    return 0


# --- target ------------------------------------------------------------------------------
def cmd_target(args: argparse.Namespace) -> int:
    from fleet.messages import Mission
    from fleet.mission import load_mission
    from fleet.pacing import freeze_startup_objects
    from ground_station.station import GroundStation

    stop = stop_on_signals()
    with _client(args).open(stop, who="ground-station target") as bus:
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


# --- monitor -----------------------------------------------------------------------------
def cmd_monitor(args: argparse.Namespace) -> int:
    from ground_station.monitor import run_monitor

    stop = stop_on_signals()
    identity = "ground" if args.operator else "monitor"  # the operator's keys command
    with _client(args, identity).open(stop, who="ground-station monitor") as bus:
        run_monitor(bus, stop, once_after_s=args.once, operator=args.operator)
    return 0


# --- commands ----------------------------------------------------------------------------
def cmd_action(args: argparse.Namespace) -> int:
    from ground_station.commands import send_command

    if args.robot is not None:
        from fleet.keys import check_id

        check_id(args.robot)
    with _one_shot_client(args, f"{args.action} NOT sent") as bus:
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


# --- record and plot ---------------------------------------------------------------------
def cmd_record(args: argparse.Namespace) -> int:
    from fleet.extras import installed
    from ground_station.recorder import start_recording

    # A lockstep simulation's frames are drawn from the recording once it is closed, so
    # drawing takes no CPU from a fleet that runs as fast as it can (unless it is watched).
    afterwards = args.sim_time and not args.view and installed("foxglove")
    view_settings = None if afterwards else _view_settings(args, recording=True)
    stop = stop_on_signals()
    with _client(args).open(stop, who="ground-station record") as bus:
        recorder = start_recording(bus, args.out, sim_time=args.sim_time)
        view = None
        try:
            if view_settings is not None:
                view = _start_view(view_settings, bus, stop, recorder)
            print(f"recording: {args.out}", flush=True)
            stop.wait(args.duration_s)
        finally:
            stop.set()
            if view is not None:
                view.close()
            recorder.close()
    print(f"recorded {recorder.recorded} messages ({recorder.rejected} malformed, dropped)")
    if afterwards:
        from ground_station.view_rebuild import add_view_frames

        # a signal now interrupts the drawing (which then leaves the recording as it was)
        # instead of setting a stop nobody waits for
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        drawn = add_view_frames(args.out, args.view_hz)
        print(f"view frames drawn from the recording: {drawn}", flush=True)
    return 0


def cmd_certs_init(args: argparse.Namespace) -> int:
    from ground_station.certs import DEFAULT_ADDRESSES, init_certs

    # the laptop's own commands dial the router on loopback: those names are always in
    addresses = tuple(dict.fromkeys([*DEFAULT_ADDRESSES, *(args.address or [])]))
    passphrase = None
    if args.ca_passphrase_file is not None:
        from ground_station.certs import read_passphrase

        passphrase = read_passphrase(args.ca_passphrase_file)
    certs = init_certs(
        args.dir, args.fleet_id, args.robots, addresses, force=args.force,
        ca_passphrase=passphrase,
    )  # fmt: skip
    print(f"certs: {certs.directory} (CA, router for {', '.join(addresses)}, ground, monitor, "
          f"{', '.join(args.robots)}, the view's operator secret); keep ca.key and "
          "operator.secret off the robots")  # fmt: skip
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from fleet.sim.fleet_run import plot_recording

    out_dir = args.out or args.recording.with_suffix("")
    drawn = plot_recording(args.recording, out_dir, args.mission)
    for mission_id, (folder, written) in drawn.items():
        print(f"mission {mission_id}: wrote {len(written)} plots to {folder}")
    return 0


def _positive_s(text: str) -> float:
    return positive(text, "number of seconds")


def _positive_hz(text: str) -> float:
    return positive(text, "rate in Hz")


def _robot_ids(text: str) -> list[str]:
    """`r1,r2,r3` as a list of robot ids, each a valid one."""
    from fleet.keys import check_id

    ids = [part.strip() for part in text.split(",") if part.strip()]
    if not ids:
        raise argparse.ArgumentTypeError("needs at least one robot id: r1,r2,r3")
    try:
        return [check_id(robot_id, "robot id") for robot_id in ids]
    except FleetError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _add_stamp_window(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stamp-window-s", type=_positive_s, default=defaults.STAMP_WINDOW_S, metavar="S",
        help="drop commands and fixes stamped further than S from this machine's clock "
        f"(real time; default {defaults.STAMP_WINDOW_S:g})",
    )  # fmt: skip


def _add_view_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--view-listen", default=f"{defaults.VIEW_HOST}:{defaults.VIEW_PORT}",
        metavar="HOST:PORT",
        help="where the view serves (default %(default)s, loopback; port 0 takes a free one)",
    )  # fmt: skip
    parser.add_argument(
        "--view-hz", type=_positive_hz, default=defaults.VIEW_HZ,
        help="frames a second (default %(default)s)",
    )  # fmt: skip
    add_view_backlog(parser)
    parser.add_argument(
        "--view-tls-cert", type=path_arg, metavar="PEM",
        help="serve wss:// with this certificate (needed for the operator services off loopback)",
    )  # fmt: skip
    parser.add_argument("--view-tls-key", type=path_arg, metavar="PEM", help="its PKCS#8 key")
    parser.add_argument(
        "--operator-secret", type=path_arg, metavar="FILE",
        help="the secret the view's clear, start and stop ask for (made there if missing; "
        "default: operator.secret in --certs DIR, else ~/.local/state/zenoh-fleet/)",
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ground-station",
        description="The operator's side of the fleet: router, mission, target, monitor, "
        "e-stop, recording.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    router = sub.add_parser("router", help="a Zenoh router in its own process")
    router.add_argument(
        "--listen", action="append", metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {defaults.ZENOH_LOCAL_ROUTER})",
    )  # fmt: skip
    router.add_argument(
        "--connect", action="append", metavar="ENDPOINT",
        help="another router to link with (repeatable; tried until it answers): linked "
        "routers route between their clients as one (plain routers only, not with --certs)",
    )  # fmt: skip
    router.add_argument(
        "--certs", type=path_arg, metavar="DIR",
        help="listen on TLS with the fleet's certificates (certs init), every client's "
        "certificate required",
    )  # fmt: skip
    router.add_argument(
        "--robots", type=_robot_ids, metavar="r1,r2,…",
        help="with --certs: enforce the fleet's access-control policy for these robots "
        "(needs --fleet-id)",
    )  # fmt: skip
    router.add_argument("--fleet-id", help="the fleet the policy is for")
    router.add_argument(
        "--no-access-control", action="store_true",
        help="with --certs and no --robots: run the TLS router open to every certified "
        "client (refused unless said)",
    )  # fmt: skip
    router.set_defaults(func=cmd_router)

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
    _add_stamp_window(run)
    run.add_argument("--view", action="store_true", help="serve the live Foxglove view too")
    _add_view_arguments(run)
    run.set_defaults(func=cmd_run)

    view = sub.add_parser("view", help="the live Foxglove view of the fleet, or of a recording")
    view.add_argument(
        "recording", nargs="?", type=path_arg, metavar="RUN.mcap",
        help="replay this recording's view channels instead of watching the fleet",
    )  # fmt: skip
    view.add_argument(
        "--speed", type=lambda text: positive(text, "speed-up"), default=1.0, metavar="K",
        help="replay at K times real time (default 1)",
    )  # fmt: skip
    view.add_argument(
        "--exit-at-end", action="store_true", help="stop serving once the replay is over"
    )
    _add_view_arguments(view)
    view.set_defaults(func=cmd_view, view=True)  # what this command is: a served view

    mission = sub.add_parser("mission", help="hand a mission to the running ground station")
    mission_sub = mission.add_subparsers(dest="mission_command", required=True, metavar="ACTION")
    push = mission_sub.add_parser("push", help="push a mission TOML or a scenario file")
    push.add_argument("file", help="the mission or scenario file (or a built-in name)")
    push.add_argument(
        "--t0-s", type=unix_time_s, help="when formation time starts (default: now + 1 s)"
    )
    _add_router_wait(push)
    push.set_defaults(func=cmd_mission_push)

    target = sub.add_parser("target", help="publish the target state")
    target.add_argument("--mission", help="take the motion model from this mission file")
    target.add_argument(
        "--from", dest="relay", metavar="KEY", type=feed_key,
        help="relay PositionFix messages from KEY, with a velocity filter",
    )  # fmt: skip
    target.add_argument("--t0-s", type=unix_time_s, help="time 0 of the motion model (default now)")
    _add_stamp_window(target)
    target.set_defaults(func=cmd_target)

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

    for action, text in (
        ("estop", "e-stop: every robot (or one) stops and stays stopped until clear"),
        ("clear", "release an e-stop (robots go idle)"),
        ("start", "start the formation"),
        ("stop", "stop the formation (wheels at zero)"),
    ):
        command = sub.add_parser(action, help=text)
        command.add_argument("--robot", metavar="ID", help="only this robot")
        _add_router_wait(command)
        command.set_defaults(func=cmd_action, action=action)

    record = sub.add_parser("record", help="record every fleet key to MCAP")
    record.add_argument("out", type=path_arg, metavar="OUT.mcap", help="the MCAP file to write")
    record.add_argument(
        "--duration-s", type=positive_of("duration in s"),
        help="stop after this long (default: never)",
    )  # fmt: skip
    record.add_argument(
        "--view", action="store_true",
        help="serve the live Foxglove view too (the recording holds its frames either way)",
    )  # fmt: skip
    record.add_argument(
        "--sim-time", action="store_true",
        help="a lockstep simulation: log every message at the fleet clock's time, as the "
        "view's frames are",
    )  # fmt: skip
    _add_view_arguments(record)
    record.set_defaults(func=cmd_record)

    plot = sub.add_parser("plot", help="the paper's six panels from a recording")
    plot.add_argument(
        "recording",
        type=path_arg,
        metavar="RUN.mcap",
        help="a fleet's recording (record, run --record)",
    )
    plot.add_argument(
        "--out", type=path_arg, metavar="DIR",
        help="where the PNGs go (default: beside the recording, named after it); a "
        "recording of several missions gets a folder each there",
    )  # fmt: skip
    plot.add_argument(
        "--mission", metavar="ID", help="only this mission of the recording (default: each)"
    )
    plot.set_defaults(func=cmd_plot)

    certs = sub.add_parser("certs", help="the fleet's CA and certificates (secure profile)")
    certs_sub = certs.add_subparsers(dest="certs_command", required=True, metavar="ACTION")
    init = certs_sub.add_parser(
        "init", help="make a fleet CA and the router's, ground's, monitor's and robots' certs"
    )
    init.add_argument("dir", type=path_arg, metavar="DIR", help="where the files go")
    init.add_argument("--fleet-id", type=fleet_id, required=True, help="the fleet's id")
    init.add_argument(
        "--robots", type=_robot_ids, required=True, metavar="r1,r2,…", help="the robots' ids"
    )
    init.add_argument(
        "--address", action="append", metavar="ADDR",
        help="an address clients reach the router at, besides 127.0.0.1 and localhost "
        "(repeatable): the ground station's WLAN address, its host name",
    )  # fmt: skip
    init.add_argument("--force", action="store_true", help="replace an existing CA")
    init.add_argument(
        "--ca-passphrase-file", type=path_arg, metavar="FILE",
        help="encrypt ca.key with the passphrase on this file's first line",
    )  # fmt: skip
    init.set_defaults(func=cmd_certs_init)

    for command in (run, push, target, monitor, view, record, *_action_parsers(sub)):
        add_zenoh_arguments(command)
    return parser


def _action_parsers(sub: argparse._SubParsersAction) -> list[argparse.ArgumentParser]:
    return [sub.choices[name] for name in ("estop", "clear", "start", "stop")]


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_command("ground-station", lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
