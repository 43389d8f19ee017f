"""`ground-station router`: a Zenoh router in a process of its own, plain or on mutual TLS
with the fleet's access-control policy; it prints where it listens."""

from __future__ import annotations

import argparse

from fleet import defaults
from fleet.cli_args import path_arg
from fleet.errors import FleetError
from fleet.signals import stop_on_signals
from fleet.wlan_thinning import wlan_thinning
from ground_station.cli.common import robot_ids


def cmd_router(args: argparse.Namespace) -> int:
    import zenoh

    from fleet.zenoh_config import CertPaths, router_config_dict, to_zenoh

    listen = args.listen or [defaults.ZENOH_LOCAL_ROUTER]
    certs = policy = None
    if args.certs is not None:
        certs = CertPaths(args.certs)  # its files checked by router_config_dict, below
        if args.connect:
            # the link would show no certificate and the policy names no router: it would
            # either pass nothing or let the other router's clients in unchecked
            raise FleetError(
                "--connect cannot link a TLS router (--certs) yet: the link presents no "
                "certificate and the fleet's policy has no subject for a router; run one "
                "TLS router for the fleet"
            )
    thinning = wlan_thinning(args.wlan_interface, args.fleet_id, args.robots, args.wlan_hz)
    if thinning is not None:  # checked here, where the router runs (its network namespace)
        import socket

        present = {name for _, name in socket.if_nameindex()}
        missing = [name for name in thinning.interfaces if name not in present]
        if missing:
            raise FleetError(
                f"--wlan-interface {', '.join(missing)}: no such interface here (this "
                f"machine has {', '.join(sorted(present))}); Zenoh would thin nothing"
            )
    if args.robots is not None and certs is None and thinning is None:
        raise FleetError(
            "--robots is for the access policy (--certs DIR) or the thinned WLAN links "
            "(--wlan-interface IFACE)"
        )
    if args.robots is not None and certs is not None:
        from fleet.access_control import access_policy

        if not args.fleet_id:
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
        quic_certs = None if args.quic_certs is None else CertPaths(args.quic_certs)
        if quic_certs is not None and certs is not None:
            raise FleetError("--quic-certs is for a plain router: with --certs, TLS is set")
        config = router_config_dict(
            listen, certs=certs, access_control=policy, connect=args.connect,
            quic_certs=quic_certs, thinning=thinning,
        )  # fmt: skip
        session = zenoh.open(to_zenoh(config))
    except FleetError:
        raise
    except Exception as err:
        from fleet.zenoh_errors import listen_error

        raise FleetError(listen_error(err, listen)) from None
    from fleet.bus import close_session
    from fleet.listeners import bound_endpoints

    try:
        print(f"router: {' '.join(bound_endpoints(session, listen))}", flush=True)
        if thinning is not None:
            print(
                f"router: robots' states and the target at most {thinning.hz:g} Hz on "
                f"{', '.join(thinning.interfaces)}", flush=True,
            )  # fmt: skip
        stop.wait()
    finally:
        # a client whose link is cut as the router stops makes Zenoh give up closing
        close_session(session)
    return 0


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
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
        "--robots", type=robot_ids, metavar="r1,r2,…",
        help="the fleet's robots: with --certs, enforce the fleet's access-control policy "
        "for them; with --wlan-interface, thin their states (needs --fleet-id)",
    )  # fmt: skip
    router.add_argument(
        "--quic-certs", type=path_arg, metavar="DIR",
        help="the router's certificate (certs init) for quic/ listeners of a plain router; "
        "clients need the CA only",
    )  # fmt: skip
    router.add_argument(
        "--wlan-interface", action="append", metavar="IFACE",
        help="an interface that faces the robots' WLAN (repeatable): on its links each "
        "robot's state and the target go at most --wlan-hz times a second (the loopback's "
        "get every one); needs --fleet-id and --robots",
    )  # fmt: skip
    router.add_argument(
        "--wlan-hz", type=float, default=defaults.WLAN_STREAM_HZ, metavar="HZ",
        help=f"the per-tick streams' rate on --wlan-interface links (default "
        f"{defaults.WLAN_STREAM_HZ:g})",
    )  # fmt: skip
    router.add_argument("--fleet-id", help="the fleet the policy or the thinning is for")
    router.add_argument(
        "--no-access-control", action="store_true",
        help="with --certs and no --robots: run the TLS router open to every certified "
        "client (refused unless said)",
    )  # fmt: skip
    router.set_defaults(func=cmd_router)
    return router
