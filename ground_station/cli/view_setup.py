"""The view as run, view and record serve it: its settings, checked before any session
opens, its start, and its options."""

from __future__ import annotations

import argparse
import sys
import threading
from dataclasses import dataclass
from typing import Any

from fleet import defaults
from fleet.cli_args import add_view_backlog, path_arg
from fleet.errors import FleetError
from ground_station.cli.common import positive_hz


def require_view() -> None:
    """Before any session opens: the view's dependency is an extra a robot does not have."""
    from fleet.extras import require

    require("foxglove", "the view")


@dataclass(frozen=True)
class ViewSettings:
    host: str
    port: int
    view_hz: float
    backlog_messages: int
    tls: Any  # ViewTls | None
    serve: bool  # live; else only into the recording
    operator_secret: Any = None  # OperatorSecret | None: served with its services
    secret_is_new: bool = False  # made now: shown once


def view_settings(
    args: argparse.Namespace, recording: bool, services: bool = True
) -> ViewSettings | None:
    """The view a command runs, checked before any session opens: served with --view,
    and written into the recording whenever it records and the view extra is there (a
    recording then opens in Foxglove like the live view). None: no view. `services`:
    False for a view that offers none (a replay), so it needs no operator secret."""
    from fleet.extras import installed

    if args.view:
        require_view()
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
    if services and args.view and services_allowed(host, tls is not None):
        from ground_station.operator_secret import default_path, load_or_make

        path = args.operator_secret or default_path(getattr(args, "certs", None))
        secret, secret_is_new = load_or_make(path)
    return ViewSettings(
        host, port, args.view_hz, args.view_backlog, tls, serve=bool(args.view),
        operator_secret=secret, secret_is_new=secret_is_new,
    )  # fmt: skip


def start_view(
    settings: ViewSettings, bus: Any, stop: threading.Event, recording: Any = None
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


def add_view_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--view-listen", default=f"{defaults.VIEW_HOST}:{defaults.VIEW_PORT}",
        metavar="HOST:PORT",
        help="where the view serves (default %(default)s, loopback; port 0 takes a free one)",
    )  # fmt: skip
    parser.add_argument(
        "--view-hz", type=positive_hz, default=defaults.VIEW_HZ,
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
