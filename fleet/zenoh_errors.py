"""Zenoh's errors in an operator's words: the endpoint named, no Rust source paths.

Zenoh's messages end with where in its Rust sources they were raised (`at
/root/.cargo/…/unicast.rs:338.`) and name endpoints as `Single(tcp/…)`; what an operator
needs is which endpoint failed and what to do about it.
"""

from __future__ import annotations

import re

_SOURCE = re.compile(r"\s*\bat\s+\S+\.rs:\d+\.?")
_SINGLE = re.compile(r"Single\(([^)]*)\)")


def plain(err: object) -> str:
    """Zenoh's text without its source paths, its endpoints as written."""
    text = _SINGLE.sub(r"\1", _SOURCE.sub("", str(err)))
    return re.sub(r"\s+", " ", text).strip().rstrip("!.").strip()


def _named(text: str, endpoints: list[str]) -> str:
    for endpoint in endpoints:
        if endpoint.split("#", 1)[0].split("?", 1)[0] in text:
            return endpoint
    return ", ".join(endpoints)


def listen_error(err: object, endpoints: list[str], hosted: bool = False) -> str:
    """Why a router could not listen; `hosted`: inside `ground-station run`, which can
    join a router that is there instead."""
    text = plain(err)
    endpoint = _named(text, endpoints)
    if "Address already in use" in text:
        join = ": use --no-router to join it" if hosted else ""
        return f"{endpoint} is in use (another router?){join}"
    if "Cannot assign requested address" in text or "Address not available" in text:
        return f"cannot listen on {endpoint}: this machine has no such address"
    if "Permission denied" in text:
        return f"cannot listen on {endpoint}: permission denied (a port below 1024?)"
    return f"cannot listen on {endpoint}: {text}"


def connect_error(err: object, endpoints: list[str]) -> str:
    """Why a client's session did not open."""
    text = plain(err)
    if "Unable to connect to any of" in text:
        why = "none there, or it refused the session"
        if endpoints and all(e.startswith("tls/") for e in endpoints):
            why = "none there, or it refused this client's certificate"
        return f"no router took the session at {', '.join(endpoints)} ({why})"
    return f"cannot open a Zenoh session to {', '.join(endpoints)}: {text}"
