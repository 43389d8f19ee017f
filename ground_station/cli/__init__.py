"""`ground-station`: the operator's command (the ground side's composition root); one
module here per subcommand, each adding its parser, assembled by `build_parser`.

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
import sys
from collections.abc import Sequence

from fleet.errors import run_command
from ground_station.cli import (
    actions,
    certs,
    mission,
    monitor,
    plot,
    record,
    router,
    run,
    target,
    view,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ground-station",
        description="The operator's side of the fleet: router, mission, target, monitor, "
        "e-stop, recording.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for subcommand in (router, run, view, mission, target, monitor):
        subcommand.add_parser(sub)
    actions.add_parsers(sub)
    for subcommand in (record, plot, certs):
        subcommand.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_command("ground-station", lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
