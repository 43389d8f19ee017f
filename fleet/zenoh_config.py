"""Zenoh session profiles: one place that builds every Zenoh configuration of the fleet.

- `local`: loopback; clients connect to the router at `tcp/127.0.0.1:7447` unless told
  otherwise.
- `wlan`: robots and tools are clients of the router on the ground station's laptop;
  lease and keep-alive make a lost robot noticed within about a second, reconnect pacing
  rejoins a restarted router within about 0.35 s.
- `--zenoh-config FILE`: a user's own json5, taken as it is (endpoints given on the
  command line still override its connect endpoints).

Every profile bounds how long a message with BLOCK congestion control may wait on a link
whose queue stays full (`ZENOH_BLOCK_WAIT_BEFORE_CLOSE_US`, one lease): a robot whose
network vanished must not hold the router's forwarding of everyone else's traffic. The
per-tick streams (robot states, truths, the target) are sent with DROP in real time anyway,
and batched (`FleetBus.declare_stream(realtime=True)`).

Robots are clients of the router, never peers (peers open direct links that a router's
access control cannot see). Multicast scouting is off unless asked for, and every listen
endpoint is explicit: a router listens where it is told, clients listen nowhere.
"""

from __future__ import annotations

import argparse
import json
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from fleet import defaults
from fleet.cli_args import fleet_id, path_arg
from fleet.errors import FleetError
from fleet.listeners import asks_any_port
from fleet.wlan_thinning import WlanThinning
from fleet.zenoh_errors import plain

Profile = Literal["local", "wlan", "secure"]
PROFILES: tuple[Profile, ...] = ("local", "wlan", "secure")


def _transport() -> dict[str, Any]:
    return {
        "shared_memory": {"enabled": defaults.ZENOH_SHARED_MEMORY},
        "unicast": {"open_timeout": defaults.ZENOH_OPEN_TIMEOUT_MS},
        "link": {
            "tx": {
                "lease": defaults.ZENOH_LEASE_MS,
                "keep_alive": defaults.ZENOH_KEEP_ALIVE,
                "queue": {
                    "congestion_control": {
                        "block": {"wait_before_close": defaults.ZENOH_BLOCK_WAIT_BEFORE_CLOSE_US}
                    }
                },
            }
        },
    }


def _retry() -> dict[str, Any]:
    return {
        "period_init_ms": defaults.ZENOH_RETRY_PERIOD_INIT_MS,
        "period_max_ms": defaults.ZENOH_RETRY_PERIOD_MAX_MS,
        "period_increase_factor": defaults.ZENOH_RETRY_PERIOD_INCREASE,
    }


# Zenoh's link protocols: those addressed by HOST:PORT, and those addressed otherwise.
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_OTHER_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")


def check_endpoint(endpoint: str, listening: bool = False) -> str:
    """`endpoint` if it can be a Zenoh endpoint (`tcp/192.168.1.10:7447`, `tls/[::1]:7447`,
    with `?metadata` or `#config` after it), else FleetError saying why. A client told to
    wait for its router would otherwise wait forever on an address that cannot exist."""
    protocol, slash, rest = str(endpoint).partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if not slash or not protocol or not address:
        raise FleetError(f"endpoint {endpoint!r} is not PROTOCOL/ADDRESS, e.g. tcp/HOST:7447")
    if protocol in _OTHER_PROTOCOLS:
        return endpoint
    if protocol not in _IP_PROTOCOLS:
        known = ", ".join((*_IP_PROTOCOLS, *_OTHER_PROTOCOLS))
        raise FleetError(f"endpoint {endpoint!r}: unknown protocol {protocol!r} ({known})")
    host, colon, port = address.rpartition(":")
    lowest = 0 if listening else 1  # a listener may ask for any free port with 0
    if not colon or not host or not port.isdigit() or not lowest <= int(port) <= 65535:
        raise FleetError(
            f"endpoint {endpoint!r} needs HOST:PORT with a port from {lowest} to 65535"
        )
    return endpoint


def client_config_dict(
    profile: Profile = "local",
    connect: list[str] | None = None,
    scouting: bool = False,
    link_ca: Path | None = None,
) -> dict[str, Any]:
    """A client's configuration: connect to the router, wait for it if it is not up yet.
    `link_ca`: the CA that signed a `quic/` router's certificate (QUIC is TLS inside, so
    its links need one even outside the secure profile; no client certificate)."""
    if profile not in PROFILES:
        raise FleetError(f"unknown Zenoh profile {profile!r}; choose one of {', '.join(PROFILES)}")
    if profile == "secure":
        raise FleetError("the secure profile needs the fleet's certificates: --certs DIR")
    endpoints = [check_endpoint(e) for e in connect or [defaults.ZENOH_LOCAL_ROUTER]]
    if profile == "wlan" and not connect:
        raise FleetError("the wlan profile needs the router's endpoint: --connect tcp/HOST:7447")
    config = {
        "mode": "client",
        # timeout -1: zenoh.open waits until the router is there (an agent started first
        # waits with its wheels stopped), then reconnects by itself whenever it goes.
        "connect": {"endpoints": endpoints, "timeout_ms": -1, "retry": _retry()},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": scouting}, "gossip": {"enabled": False}},
        "transport": _transport(),
    }
    if link_ca is not None:
        config["transport"]["link"]["tls"] = {"root_ca_certificate": str(link_ca)}
    return config


def router_config_dict(
    listen: list[str], scouting: bool = False, certs: CertPaths | None = None,
    access_control: dict[str, Any] | None = None, connect: list[str] | None = None,
    quic_certs: CertPaths | None = None, thinning: WlanThinning | None = None,
) -> dict[str, Any]:  # fmt: skip
    """A router listening exactly on `listen`; with `certs`, on TLS with every client's
    certificate required (mutual TLS), and with `access_control`, that policy. With
    `connect`, it links to those routers (tried again and again while they are not up):
    routers so linked route between their clients as one. `quic_certs`: the router's
    certificate for its `quic/` listeners, clients not asked for theirs (QUIC is TLS
    inside; this is not the secure profile). `thinning`: the per-tick streams thinned on
    its WLAN interfaces (fleet.wlan_thinning)."""
    if not listen:
        raise FleetError("a router needs at least one listen endpoint, e.g. tcp/127.0.0.1:7447")
    listen = [check_endpoint(e, listening=True) for e in listen]
    links = [check_endpoint(e) for e in connect or []]
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {
            "endpoints": links,
            "timeout_ms": -1,
            "exit_on_failure": False,
            "retry": _retry(),
        },
        "scouting": {"multicast": {"enabled": scouting}},
        "transport": _transport(),
    }
    if certs is not None:
        _require_tls(listen, "listen")
        certs.check("router")
        config["transport"]["link"]["tls"] = {
            "root_ca_certificate": str(certs.ca),
            "listen_certificate": str(certs.cert("router")),
            "listen_private_key": str(certs.key("router")),
            "enable_mtls": True,
        }
    elif quic_certs is not None:
        quic_certs.check("router")
        config["transport"]["link"]["tls"] = {
            "root_ca_certificate": str(quic_certs.ca),
            "listen_certificate": str(quic_certs.cert("router")),
            "listen_private_key": str(quic_certs.key("router")),
        }
    if access_control is not None:
        config["access_control"] = access_control
    if thinning is not None:
        config["downsampling"] = thinning.downsampling()
    if any(asks_any_port(e) for e in listen):
        # the router reads back the port it got (fleet.listeners); nobody may write here
        config["adminspace"] = {"enabled": True, "permissions": {"read": True, "write": False}}
    return config


@dataclass(frozen=True)
class CertPaths:
    """A fleet's certificate folder (`ground-station certs init` makes it): `ca.pem`, and
    `<name>.pem` / `<name>.key` for the router, `ground`, `monitor` and each robot."""

    directory: Path

    @property
    def ca(self) -> Path:
        return self.directory / "ca.pem"

    def cert(self, name: str) -> Path:
        return self.directory / f"{name}.pem"

    def key(self, name: str) -> Path:
        return self.directory / f"{name}.key"

    def check(self, name: str) -> None:
        """FleetError naming the first file a session as `name` needs that is missing or
        is not what it should be (Zenoh would only fail to connect, again and again): the
        CA and the certificate as PEM certificates, the key as its certificate's
        unencrypted private key. Read with the standard library's TLS, as a robot has no
        X.509 library."""
        for path in (self.ca, self.cert(name), self.key(name)):
            if not path.is_file():
                raise FleetError(f"no {path}: make the fleet's certificates with "
                                 "ground-station certs init")  # fmt: skip
        import ssl  # here: only the secure profile pays for importing it

        context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        for path in (self.ca, self.cert(name)):
            try:
                context.load_verify_locations(cafile=str(path))
            except (ssl.SSLError, OSError, ValueError) as err:
                raise FleetError(f"{path}: not a PEM certificate ({_tls_reason(err)})") from None
        try:  # an encrypted key is refused, not asked for (Zenoh takes none)
            context.load_cert_chain(str(self.cert(name)), str(self.key(name)), lambda: b"")
        except (ssl.SSLError, OSError, ValueError) as err:
            raise FleetError(
                f"{self.key(name)}: not the unencrypted private key of {self.cert(name)} "
                f"({_tls_reason(err)})"
            ) from None


def _tls_reason(err: Exception) -> str:
    """What the TLS library says is wrong: its reason (NO_CERTIFICATE_OR_CRL_FOUND, …)."""
    return str(getattr(err, "reason", None) or err)


def secure_client_config_dict(
    connect: list[str], certs: CertPaths, identity: str
) -> dict[str, Any]:
    """A client of a TLS router that proves who it is (its certificate's CN = `identity`)."""
    _require_tls(connect, "connect")
    certs.check(identity)
    config = client_config_dict("wlan", connect)
    config["transport"]["link"]["tls"] = _client_tls(certs, identity)
    return config


def _client_tls(certs: CertPaths, identity: str) -> dict[str, Any]:
    # enable_mtls on the client too: without it the certificate is silently not sent
    return {
        "root_ca_certificate": str(certs.ca),
        "enable_mtls": True,
        "connect_certificate": str(certs.cert(identity)),
        "connect_private_key": str(certs.key(identity)),
    }


def _secure_overrides(certs: CertPaths, identity: str) -> dict[str, Any]:
    """What the secure profile sets in a user's own file, whatever the file says: a client
    of the router (no peer links around its policy), listening nowhere, no scouting, and
    mutual TLS with this identity's certificate (the whole `tls` section replaced)."""
    certs.check(identity)
    return {
        "mode": "client",
        "listen/endpoints": [],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tls": _client_tls(certs, identity),
    }


def _require_tls(endpoints: list[str], what: str) -> None:
    plain = [e for e in endpoints if not str(e).startswith("tls/")]
    if plain:
        raise FleetError(f"the secure profile {what}s on tls/ endpoints only, not {plain}")
    # an endpoint's own link settings (tls/host:port#verify_name_on_connect=false) would
    # sit under the profile's TLS settings, and could weaken them
    configured = [e for e in endpoints if "#" in str(e)]
    if configured:
        raise FleetError(
            f"the secure profile takes no settings of an endpoint's own (#…): {configured}"
        )


def load_config_file(
    path: Path, connect: list[str] | None = None,
    secure: tuple[CertPaths, str] | None = None,
) -> dict[str, Any] | str:  # fmt: skip
    """A user's json5 file (zenoh parses json5), with `connect` overriding its own
    endpoints; with `secure` (the fleet's certificates and the identity to show), the
    secure profile's settings win over the file's and its endpoints must be tls/ ones."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise FleetError(f"cannot read Zenoh config {path}: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise FleetError(f"Zenoh config {path} is not UTF-8 text: {err}") from None
    overrides: dict[str, Any] = {}
    if connect:
        overrides["connect/endpoints"] = [check_endpoint(e) for e in connect]
    if secure is not None:
        if connect:
            _require_tls(connect, "connect")
        overrides |= _secure_overrides(*secure)
    elif not overrides:
        return text
    return {"__json5__": text, "__overrides__": overrides, "__source__": str(path),
            "__tls_only__": secure is not None}  # fmt: skip


def sibling_config(config: dict[str, Any] | str) -> dict[str, Any]:
    """A second session's configuration like `config` (the same router and identity),
    listening nowhere and with an id of its own (a router refuses a second session with
    a file's fixed `id`)."""
    zid = f"{secrets.randbelow(15) + 1:x}{secrets.token_hex(16)[1:]}"  # no leading zero
    if isinstance(config, str):
        config = {"__json5__": config, "__overrides__": {}, "__tls_only__": False,
                  "__source__": "the Zenoh configuration"}  # fmt: skip
    if "__json5__" in config:
        return {**config, "__overrides__": {**config["__overrides__"],
                                            "listen/endpoints": [], "id": zid}}  # fmt: skip
    return {**config, "listen": {"endpoints": []}, "id": zid}


def certificate_of(config: dict[str, Any] | str) -> str | None:
    """The certificate a session so configured presents (secure profile), if it says."""
    if isinstance(config, str):
        return None
    tls = config.get("__overrides__", {}).get("transport/link/tls")
    if tls is None:
        tls = config.get("transport", {}).get("link", {}).get("tls", {})
    return tls.get("connect_certificate")


def router_endpoints(config: dict[str, Any] | str) -> str:
    """Where a session so configured looks for its router, as the configuration says."""
    if isinstance(config, dict) and "connect" in config:
        return ", ".join(config["connect"].get("endpoints") or []) or "(no endpoint)"
    if isinstance(config, dict) and "connect/endpoints" in config.get("__overrides__", {}):
        return ", ".join(config["__overrides__"]["connect/endpoints"])
    return "the endpoints of its configuration file"


def to_zenoh(config: dict[str, Any] | str) -> Any:
    """Build a `zenoh.Config`; FleetError with zenoh's reason if it refuses."""
    import zenoh

    try:
        if isinstance(config, str):
            return zenoh.Config.from_json5(config)
        if "__json5__" in config:
            built = zenoh.Config.from_json5(config["__json5__"])
            for key, value in config["__overrides__"].items():
                built.insert_json5(key, json.dumps(value))
        else:
            return zenoh.Config.from_json5(json.dumps(config))
    except Exception as err:  # zenoh raises ZError / ValueError with its own text
        raise FleetError(f"invalid Zenoh configuration: {plain(err)}") from None
    if config["__tls_only__"]:
        endpoints = json.loads(built.get_json("connect/endpoints")) or []
        if not endpoints or any(not str(e).startswith("tls/") for e in endpoints):
            raise FleetError(
                f"the secure profile connects on tls/ endpoints only: {config['__source__']} "
                f"connects to {endpoints or 'nothing'} (give tls/HOST:PORT there or with "
                "--connect)"
            )
        _require_tls(endpoints, "connect")
    return built


# --- the one argument group every command shares ------------------------------------------
def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("Zenoh")
    group.add_argument(
        "--profile", choices=PROFILES, default=None,
        help="session profile: local (loopback, the default), wlan (needs --connect) or secure "
        "(mutual TLS to a router enforcing the fleet's policy: --connect tls/…, --certs DIR)",
    )  # fmt: skip
    group.add_argument(
        "--connect", action="append", metavar="ENDPOINT",
        help=f"router endpoint to connect to (repeatable; default {defaults.ZENOH_LOCAL_ROUTER})",
    )  # fmt: skip
    group.add_argument(
        "--zenoh-config", type=path_arg, metavar="FILE", help="your own Zenoh json5 configuration"
    )
    group.add_argument(
        "--certs", type=path_arg, metavar="DIR",
        help="the fleet's certificates (ground-station certs init), for --profile secure",
    )  # fmt: skip
    group.add_argument(
        "--fleet-id", type=fleet_id, default=None,
        help=f"the fleet's id (default {defaults.FLEET_ID})",
    )  # fmt: skip


def client_config_from_args(
    args: argparse.Namespace, identity: str = "ground"
) -> dict[str, Any] | str:
    """The session a command opens (`client_config` from its flags)."""
    return client_config(
        args.profile or "local", args.connect, args.certs, identity,
        getattr(args, "zenoh_config", None),
    )  # fmt: skip


def client_config(
    profile: Profile, connect: list[str] | None, certs: Path | None, identity: str,
    config_file: Path | None = None,
) -> dict[str, Any] | str:  # fmt: skip
    """The session a command or an agent opens: a profile's, or the user's own json5
    file. Under `secure` it shows the certificate named `identity` (ground, monitor, or a
    robot's id), and a file of one's own keeps its settings but never drops the secure
    ones: they are laid over it."""
    if config_file is None:
        return profile_config(profile, connect, certs, identity)
    secure = None
    if profile == "secure":
        if certs is None:
            raise FleetError("the secure profile needs the fleet's certificates: --certs DIR")
        secure = (CertPaths(certs), identity)
    return load_config_file(config_file, connect, secure)


def profile_config(
    profile: Profile, connect: list[str] | None, certs: Path | None, identity: str
) -> dict[str, Any]:
    """A client of a profile; `secure` needs `certs` and tls/ endpoints."""
    if profile == "secure":
        if certs is None:
            raise FleetError("the secure profile needs the fleet's certificates: --certs DIR")
        if not connect:
            raise FleetError("the secure profile needs the router's endpoint: --connect tls/…")
        return secure_client_config_dict(connect, CertPaths(certs), identity)
    return client_config_dict(profile, connect)
