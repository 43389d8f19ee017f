"""`ground-station plot RUN.mcap`: the paper's six panels from a recording, per mission."""

from __future__ import annotations

import argparse

from fleet.cli_args import path_arg


def cmd_plot(args: argparse.Namespace) -> int:
    from fleet.sim.fleet_run import plot_recording

    out_dir = args.out or args.recording.with_suffix("")
    drawn = plot_recording(args.recording, out_dir, args.mission)
    for mission_id, result in drawn.items():
        if isinstance(result, str):
            print(f"mission {mission_id}: {result}")
        else:
            folder, written = result
            print(f"mission {mission_id}: wrote {len(written)} plots to {folder}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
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
    return plot
