"""Zenoh session profiles: one place that builds every Zenoh configuration of the fleet.

- `local`: loopback; clients connect to the router at `tcp/127.0.0.1:7447` unless told
  otherwise.
- `wlan`: robots and tools are clients of the router on the ground station's laptop;
  lease and keep-alive make a lost robot noticed within about a second, reconnect pacing
  rejoins a restarted router within about 0.35 s.
- `--zenoh-config FILE`: a user's own json5, taken as it is (endpoints given on the
  command line still override its connect endpoints).

Robots are clients of the router, never peers (peers open direct links that a router's
access control cannot see). Multicast scouting is off unless asked for, and every listen
endpoint is explicit: a router listens where it is told, clients listen nowhere.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Literal

from fleet import defaults
from fleet.errors import FleetError

Profile = Literal["local", "wlan"]
PROFILES: tuple[Profile, ...] = ("local", "wlan")


def _transport() -> dict[str, Any]:
    return {
        "unicast": {"open_timeout": defaults.ZENOH_OPEN_TIMEOUT_MS},
        "link": {"tx": {"lease": defaults.ZENOH_LEASE_MS, "keep_alive": defaults.ZENOH_KEEP_ALIVE}},
    }


def _retry() -> dict[str, Any]:
    return {
        "period_init_ms": defaults.ZENOH_RETRY_PERIOD_INIT_MS,
        "period_max_ms": defaults.ZENOH_RETRY_PERIOD_MAX_MS,
        "period_increase_factor": defaults.ZENOH_RETRY_PERIOD_INCREASE,
    }


def client_config_dict(
    profile: Profile = "local",
    connect: list[str] | None = None,
    scouting: bool = False,
) -> dict[str, Any]:
    """A client's configuration: connect to the router, wait for it if it is not up yet."""
    if profile not in PROFILES:
        raise FleetError(f"unknown Zenoh profile {profile!r}; choose one of {', '.join(PROFILES)}")
    endpoints = connect or [defaults.ZENOH_LOCAL_ROUTER]
    if profile == "wlan" and not connect:
        raise FleetError("the wlan profile needs the router's endpoint: --connect tcp/HOST:7447")
    return {
        "mode": "client",
        # timeout -1: zenoh.open waits until the router is there (an agent started first
        # waits with its wheels stopped), then reconnects by itself whenever it goes.
        "connect": {"endpoints": endpoints, "timeout_ms": -1, "retry": _retry()},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": scouting}, "gossip": {"enabled": False}},
        "transport": _transport(),
    }


def router_config_dict(listen: list[str], scouting: bool = False) -> dict[str, Any]:
    """A router listening exactly on `listen`."""
    if not listen:
        raise FleetError("a router needs at least one listen endpoint, e.g. tcp/127.0.0.1:7447")
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": scouting}},
        "transport": _transport(),
    }


def load_config_file(path: Path, connect: list[str] | None = None) -> dict[str, Any] | str:
    """A user's json5 file as text (zenoh parses json5), with `connect` overriding its own."""
    try:
        text = path.read_text()
    except OSError as err:
        raise FleetError(f"cannot read Zenoh config {path}: {err.strerror or err}") from None
    if connect:
        return {"__json5__": text, "connect/endpoints": connect}
    return text


def to_zenoh(config: dict[str, Any] | str) -> Any:
    """Build a `zenoh.Config`; FleetError with zenoh's reason if it refuses."""
    import zenoh

    try:
        if isinstance(config, str):
            return zenoh.Config.from_json5(config)
        if "__json5__" in config:
            built = zenoh.Config.from_json5(config["__json5__"])
            built.insert_json5("connect/endpoints", json.dumps(config["connect/endpoints"]))
            return built
        return zenoh.Config.from_json5(json.dumps(config))
    except Exception as err:  # zenoh raises ZError / ValueError with its own text
        raise FleetError(f"invalid Zenoh configuration: {err}") from None


# --- the one argument group every command shares ------------------------------------------
def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("Zenoh")
    group.add_argument(
        "--profile", choices=PROFILES, default=None,
        help="session profile: local (loopback, the default) or wlan (lease 1 s, fast reconnect)",
    )  # fmt: skip
    group.add_argument(
        "--connect", action="append", metavar="ENDPOINT",
        help=f"router endpoint to connect to (repeatable; default {defaults.ZENOH_LOCAL_ROUTER})",
    )  # fmt: skip
    group.add_argument(
        "--zenoh-config", type=Path, metavar="FILE", help="your own Zenoh json5 configuration"
    )
    group.add_argument(
        "--fleet-id", default=None, help=f"the fleet's id (default {defaults.FLEET_ID})"
    )


def client_config_from_args(args: argparse.Namespace) -> dict[str, Any] | str:
    if getattr(args, "zenoh_config", None):
        return load_config_file(args.zenoh_config, args.connect)
    return client_config_dict(args.profile or "local", args.connect)
