"""Endpoints are checked where they are configured: a client told to wait for its router
would otherwise wait forever on an address that cannot exist."""

import pytest

from fleet.errors import FleetError
from fleet.zenoh_config import (
    check_endpoint,
    client_config_dict,
    load_config_file,
    router_config_dict,
)


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/127.0.0.1:7447", "tls/[::1]:7447", "udp/robot-3.local:7447",
     "tcp/192.168.1.10:7447?iface=wlan0", "tcp/10.0.0.1:7447#so_sndbuf=65000",
     "unixsock-stream//tmp/zenoh.sock"],
)  # fmt: skip
def test_good_endpoints_pass_as_they_are(endpoint):
    assert check_endpoint(endpoint) == endpoint


@pytest.mark.parametrize(
    ("endpoint", "complaint"),
    [
        ("127.0.0.1:7447", "PROTOCOL/ADDRESS"),
        ("tcp/", "PROTOCOL/ADDRESS"),
        ("tpc/127.0.0.1:7447", "unknown protocol 'tpc'"),
        ("tcp/127.0.0.1", "HOST:PORT"),
        ("tcp/127.0.0.1:99999", "port from 1 to 65535"),
        ("tcp/127.0.0.1:0", "port from 1 to 65535"),
        ("tcp/:7447", "HOST:PORT"),
        ("tcp/127.0.0.1:74a7", "HOST:PORT"),
    ],
)
def test_a_bad_endpoint_is_refused_saying_why(endpoint, complaint):
    with pytest.raises(FleetError, match=complaint):
        check_endpoint(endpoint)


def test_every_way_in_checks_its_endpoints(tmp_path):
    with pytest.raises(FleetError, match="99999"):
        client_config_dict("wlan", ["tcp/192.0.2.1:99999"])
    with pytest.raises(FleetError, match="unknown protocol"):
        router_config_dict(["tpc/127.0.0.1:7447"])
    # a listener may take any free port
    assert router_config_dict(["tcp/127.0.0.1:0"])["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    own = tmp_path / "zenoh.json5"
    own.write_text("{mode: 'client'}")
    with pytest.raises(FleetError, match="HOST:PORT"):
        load_config_file(own, ["tcp/192.0.2.1"])


@pytest.mark.parametrize("profile", ["local", "wlan"])
def test_a_client_is_a_client_that_listens_nowhere_and_scouts_only_when_asked(profile):
    import json

    import zenoh

    connect = ["tcp/192.168.1.10:7447"]
    config = client_config_dict(profile, connect)
    assert config["mode"] == "client"  # never a peer: the router sees every link
    assert config["listen"]["endpoints"] == []
    assert config["connect"]["endpoints"] == connect
    assert config["scouting"]["multicast"]["enabled"] is False
    assert config["scouting"]["gossip"]["enabled"] is False
    assert client_config_dict(profile, connect, scouting=True)["scouting"]["multicast"][
        "enabled"
    ] is True  # fmt: skip
    # the timing the profile promises: a lost robot noticed within 2 s (the lease), a
    # restarted router tried again at least every second while it is away
    link = config["transport"]["link"]["tx"]
    assert link["lease"] <= 2000 and link["keep_alive"] >= 2
    retry = config["connect"]["retry"]
    assert retry["period_init_ms"] <= retry["period_max_ms"] <= 1000
    assert config["connect"]["timeout_ms"] == -1  # an agent waits for its router
    zenoh.Config.from_json5(json.dumps(config))  # and Zenoh takes it as it is


def test_a_router_listens_exactly_where_it_is_told():
    import json

    import zenoh

    config = router_config_dict(["tcp/127.0.0.1:7447", "tcp/[::1]:7447"])
    assert config["mode"] == "router"
    assert config["listen"]["endpoints"] == ["tcp/127.0.0.1:7447", "tcp/[::1]:7447"]
    assert config["connect"]["endpoints"] == []
    assert config["scouting"]["multicast"]["enabled"] is False
    zenoh.Config.from_json5(json.dumps(config))


HOSTILE_FILE = """{
  mode: "peer",
  connect: { endpoints: ["tcp/192.0.2.1:7447"] },
  listen: { endpoints: ["tcp/0.0.0.0:7447"] },
  scouting: { multicast: { enabled: true }, gossip: { enabled: true } },
  transport: { link: { tls: { verify_name_on_connect: false }, tx: { lease: 3000 } } },
}"""


def test_a_file_of_ones_own_under_the_secure_profile_keeps_its_settings_but_not_over_tls(
    tmp_path,
):
    """A robot's own json5 that would make it a peer listening everywhere, with plain
    endpoints and no TLS: the secure profile's settings win, its other settings stay."""
    import json

    from fleet.zenoh_config import client_config, to_zenoh
    from ground_station.certs import init_certs

    certs = init_certs(tmp_path / "certs", "f", ["r1"])
    own = tmp_path / "zenoh-robot.json5"
    own.write_text(HOSTILE_FILE)
    built = to_zenoh(client_config("secure", ["tls/192.0.2.1:7447"], certs.directory, "r1", own))

    def get(key):
        return json.loads(built.get_json(key))

    assert get("mode") == "client" and get("listen/endpoints") == []
    assert get("connect/endpoints") == ["tls/192.0.2.1:7447"]
    assert get("scouting/multicast/enabled") is False and get("scouting/gossip/enabled") is False
    tls = get("transport/link/tls")
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is None  # default: on
    assert tls["connect_certificate"] == str(certs.cert("r1"))
    assert tls["root_ca_certificate"] == str(certs.ca)
    assert get("transport/link/tx/lease") == 3000  # the file's own
    # without endpoints given, the file's must be tls/ ones
    with pytest.raises(FleetError, match=r"tls/ endpoints only: .*zenoh-robot.json5 connects"):
        to_zenoh(client_config("secure", None, certs.directory, "r1", own))
    with pytest.raises(FleetError, match="tls/ endpoints only"):
        client_config("secure", ["tcp/192.0.2.1:7447"], certs.directory, "r1", own)
    with pytest.raises(FleetError, match="--certs DIR"):
        client_config("secure", None, None, "r1", own)
    weakened = "tls/192.0.2.1:7447#verify_name_on_connect=false"  # under the profile's TLS
    with pytest.raises(FleetError, match="no settings of an endpoint's own"):
        client_config("secure", [weakened], certs.directory, "r1", own)
    own.write_text(f'{{connect: {{endpoints: ["{weakened}"]}}}}')
    with pytest.raises(FleetError, match="no settings of an endpoint's own"):
        to_zenoh(client_config("secure", None, certs.directory, "r1", own))
    own.write_text('{connect: {endpoints: ["tls/192.0.2.1:7447"]}}')
    built = to_zenoh(client_config("secure", None, certs.directory, "r1", own))
    assert json.loads(built.get_json("connect/endpoints")) == ["tls/192.0.2.1:7447"]
    # other profiles take the file as it is
    own.write_text(HOSTILE_FILE)
    assert client_config("wlan", None, None, "r1", own) == HOSTILE_FILE


def test_a_command_under_the_secure_profile_with_its_own_file_keeps_tls(tmp_path):
    import argparse
    import json

    from fleet.zenoh_config import add_zenoh_arguments, client_config_from_args, to_zenoh
    from ground_station.certs import init_certs

    certs = init_certs(tmp_path / "certs", "f", ["r1"])
    own = tmp_path / "zenoh.json5"
    own.write_text(HOSTILE_FILE)
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    args = parser.parse_args(["--profile", "secure", "--zenoh-config", str(own), "--certs",
                              str(certs.directory), "--connect", "tls/127.0.0.1:7447"])  # fmt: skip
    built = to_zenoh(client_config_from_args(args, "monitor"))
    tls = json.loads(built.get_json("transport/link/tls"))
    assert tls["connect_certificate"] == str(certs.cert("monitor"))


def test_a_port_in_use_is_one_line_naming_it_and_no_message_shows_rust_sources(capsys):
    import socket

    from fleet.zenoh_errors import plain
    from ground_station.cli import main

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        assert main(["run", "paper-case-1", "--listen", endpoint, "--connect", endpoint]) == 2
        err = capsys.readouterr().err
        assert err == (
            f"ground-station: error: {endpoint} is in use (another router?): use --no-router "
            "to join it\n"
        )
        assert main(["router", "--listen", endpoint]) == 2
        assert capsys.readouterr().err == (
            f"ground-station: error: {endpoint} is in use (another router?)\n"
        )
    raw = ("Invalid id: 0abc - Leading 0s are not valid at /root/.cargo/git/checkouts/zenoh-9c5"
           "/cc83980/commons/zenoh-protocol/src/core/mod.rs:210.")  # fmt: skip
    assert plain(raw) == "Invalid id: 0abc - Leading 0s are not valid"
    from fleet.zenoh_config import to_zenoh

    with pytest.raises(FleetError) as refused:
        to_zenoh({"id": "0abc"})
    assert ".rs:" not in str(refused.value) and "Leading 0s" in str(refused.value)
