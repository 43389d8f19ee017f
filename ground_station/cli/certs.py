"""`ground-station certs init DIR`: the fleet's CA, certificates and operator secret."""

from __future__ import annotations

import argparse

from fleet.cli_args import fleet_id, path_arg
from ground_station.cli.common import robot_ids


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


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    certs = sub.add_parser("certs", help="the fleet's CA and certificates (secure profile)")
    certs_sub = certs.add_subparsers(dest="certs_command", required=True, metavar="ACTION")
    init = certs_sub.add_parser(
        "init", help="make a fleet CA and the router's, ground's, monitor's and robots' certs"
    )
    init.add_argument("dir", type=path_arg, metavar="DIR", help="where the files go")
    init.add_argument("--fleet-id", type=fleet_id, required=True, help="the fleet's id")
    init.add_argument(
        "--robots", type=robot_ids, required=True, metavar="r1,r2,…", help="the robots' ids"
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
    return certs
