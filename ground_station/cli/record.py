"""`ground-station record OUT.mcap`: every fleet key to MCAP, with the view's frames."""

from __future__ import annotations

import argparse
import signal

from fleet.cli_args import path_arg, positive_of
from fleet.signals import stop_on_signals
from fleet.zenoh_config import add_zenoh_arguments
from ground_station.cli.common import client
from ground_station.cli.view_setup import add_view_arguments, start_view, view_settings


def cmd_record(args: argparse.Namespace) -> int:
    from fleet.extras import installed
    from ground_station.recorder import start_recording

    # A lockstep simulation's frames are drawn from the recording once it is closed, so
    # drawing takes no CPU from a fleet that runs as fast as it can (unless it is watched).
    afterwards = args.sim_time and not args.view and installed("foxglove")
    settings = None if afterwards else view_settings(args, recording=True)
    stop = stop_on_signals()
    with client(args).open(stop, who="ground-station record") as bus:
        recorder = start_recording(bus, args.out, sim_time=args.sim_time)
        view = None
        try:
            if settings is not None:
                view = start_view(settings, bus, stop, recorder)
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


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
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
    add_view_arguments(record)
    record.set_defaults(func=cmd_record)
    add_zenoh_arguments(record)
    return record
