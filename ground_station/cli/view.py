"""`ground-station view [RUN.mcap]`: the live Foxglove view of the fleet, or a recording's
view replayed."""

from __future__ import annotations

import argparse

from fleet.cli_args import path_arg, positive
from fleet.signals import stop_on_signals
from fleet.zenoh_config import add_zenoh_arguments
from ground_station.cli.common import client
from ground_station.cli.view_setup import (
    add_view_arguments,
    require_view,
    start_view,
    view_settings,
)


def cmd_view(args: argparse.Namespace) -> int:
    from fleet.pacing import freeze_startup_objects

    require_view()
    if args.recording is not None:
        return _replay(args)
    settings = view_settings(args, recording=False)  # served: the parser sets `view`
    assert settings is not None
    stop = stop_on_signals()
    with client(args).open(stop, who="ground-station view") as bus:
        view = start_view(settings, bus, stop)
        freeze_startup_objects()
        try:
            stop.wait()
        finally:
            view.close()
    return 0


def _replay(args: argparse.Namespace) -> int:
    from ground_station.view import app_url
    from ground_station.view_replay import Replay

    # checked as the live view's: the address, the TLS pair (a replay offers no services,
    # so no operator secret)
    settings = view_settings(args, recording=False, services=False)
    assert settings is not None
    stop = stop_on_signals()
    replay = Replay(
        args.recording, settings.host, settings.port, speed=args.speed,
        backlog_messages=args.view_backlog, tls=settings.tls,
    )  # fmt: skip
    try:
        url = replay.url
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


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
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
    add_view_arguments(view)
    view.set_defaults(func=cmd_view, view=True)  # what this command is: a served view
    add_zenoh_arguments(view)
    return view
