"""What the ground station's subcommands share: their session, their argument types."""

from __future__ import annotations

import argparse
from typing import Any

from fleet import defaults
from fleet.cli_args import positive, positive_of
from fleet.errors import FleetError


def fleet_id_of(args: argparse.Namespace) -> str:
    return args.fleet_id or defaults.FLEET_ID


def client(args: argparse.Namespace, identity: str = "ground") -> Any:
    """The command's session; under the secure profile it shows `identity`'s certificate."""
    from fleet.bus import FleetBus
    from fleet.zenoh_config import client_config_from_args

    return FleetBus(client_config_from_args(args, identity), fleet_id_of(args))


def one_shot_client(args: argparse.Namespace, not_done: str) -> Any:
    """The session of a command that sends once: if no router answers in `--wait-s`,
    FleetError saying `not_done` (what did not happen)."""
    try:
        return client(args).open(timeout_s=args.wait_s)
    except FleetError as err:
        raise FleetError(f"{not_done}: {err}") from None


def add_router_wait(parser: argparse.ArgumentParser) -> None:
    wait_s = defaults.ONE_SHOT_ROUTER_WAIT_S
    parser.add_argument(
        "--wait-s", type=positive_of("time in s"), default=wait_s, metavar="S",
        help=f"give up, sending nothing, if no router answers within S (default {wait_s:g})",
    )  # fmt: skip


# --- router ------------------------------------------------------------------------------


def positive_s(text: str) -> float:
    return positive(text, "number of seconds")


def positive_hz(text: str) -> float:
    return positive(text, "rate in Hz")


def robot_ids(text: str) -> list[str]:
    """`r1,r2,r3` as a list of robot ids, each a valid one."""
    from fleet.keys import check_id

    ids = [part.strip() for part in text.split(",") if part.strip()]
    if not ids:
        raise argparse.ArgumentTypeError("needs at least one robot id: r1,r2,r3")
    try:
        return [check_id(robot_id, "robot id") for robot_id in ids]
    except FleetError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_stamp_window(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stamp-window-s", type=positive_s, default=defaults.STAMP_WINDOW_S, metavar="S",
        help="drop commands and fixes stamped further than S from this machine's clock "
        f"(real time; default {defaults.STAMP_WINDOW_S:g})",
    )  # fmt: skip
