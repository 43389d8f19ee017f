"""Where a router really listens: an endpoint asking for port 0 (any free port) is told
the port the system gave it, so that whoever starts a router on a port of its own never
races another process for a port it chose first and released.

A router asked for port 0 has its admin space on (read only), and reads its own
`@/<zid>/router` entry for the locators it bound; `router_config_dict` enables it for that
case alone.
"""

from __future__ import annotations

import json
from typing import Any

from fleet.errors import FleetError

ADMIN_REPLY_TIMEOUT_S = 2.0


def asks_any_port(endpoint: str) -> bool:
    """Whether `endpoint` (`tcp/127.0.0.1:0`, `tls/[::1]:0#…`) leaves the port to the system."""
    address = endpoint.partition("/")[2].split("?", 1)[0].split("#", 1)[0]
    return address.rpartition(":")[2] == "0"


def bound_endpoints(session: Any, listen: list[str]) -> list[str]:
    """The endpoints the router on `session` listens on: `listen` itself unless one asks
    for port 0, else the locators the router bound (each with its real port)."""
    if not any(asks_any_port(e) for e in listen):
        return list(listen)
    zid = session.info.zid()
    for reply in session.get(f"@/{zid}/router", timeout=ADMIN_REPLY_TIMEOUT_S):
        if reply.ok is not None:
            locators = json.loads(reply.ok.payload.to_string()).get("locators") or []
            if locators:
                return [str(locator) for locator in locators]
    raise FleetError(f"the router listens on {', '.join(listen)} but could not say on which port")
