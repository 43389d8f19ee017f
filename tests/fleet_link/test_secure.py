"""The secure profile's transport: the fleet's certificates, a router on TLS that requires
every client's certificate, and the clients it refuses. Real sessions on loopback."""

import contextlib
import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from tests_fleet_helpers import robot_state
from waiting import eventually

from fleet import defaults
from fleet.bus import FleetBus
from fleet.errors import FleetError
from fleet.messages import RobotState
from fleet.sim.processes import ANY_PORT_TLS, ChildGroup, command
from fleet.zenoh_config import (
    CertPaths,
    client_config_dict,
    router_config_dict,
    secure_client_config_dict,
)
from ground_station.certs import init_certs

FLEET = "sec"


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return init_certs(tmp_path_factory.mktemp("certs"), FLEET, ["r1", "r2"])


@contextlib.contextmanager
def tls_router_process(certs, log_dir, *policy):
    """`ground-station router` on TLS with the fleet's certificates (and `policy` flags)."""
    with ChildGroup(log_dir) as children:
        yield children.start(
            "router", command("ground_station.cli", "router", "--listen", ANY_PORT_TLS,
                              "--certs", str(certs.directory), *policy),
        ).wait_for_router(60.0)  # fmt: skip


@pytest.fixture(scope="module")
def tls_router(certs, tmp_path_factory):
    logs = tmp_path_factory.mktemp("tls-router")
    with tls_router_process(certs, logs, "--no-access-control") as endpoint:
        yield endpoint


def load(path):
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_the_fleet_ca_signs_a_server_and_a_client_certificate_per_party(certs):
    ca = load(certs.ca)
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    router = load(certs.cert("router"))
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in sans.get_values_for_type(x509.DNSName)
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    usage = router.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert list(usage) == [ExtendedKeyUsageOID.SERVER_AUTH]
    for name in ("ground", "monitor", "r1", "r2"):
        cert = load(certs.cert(name))
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert list(usage) == [ExtendedKeyUsageOID.CLIENT_AUTH]
    for key in [*certs.directory.glob("*.key"), certs.directory / "operator.secret"]:
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key


def test_init_refuses_to_replace_a_ca_and_bad_ids(certs, tmp_path):
    with pytest.raises(FleetError, match="would lock out every robot"):
        init_certs(certs.directory, FLEET, ["r1"])
    with pytest.raises(FleetError, match="reserved"):
        init_certs(tmp_path / "x", FLEET, ["r1", "monitor"])
    with pytest.raises(FleetError, match="repeat"):
        init_certs(tmp_path / "y", FLEET, ["r1", "r1"])
    # the last: a name one character from valid, checked at once (no regex backtracking)
    for address in ("", "not a host!", "tcp/192.0.2.1:7447", "a" * 60 + "!"):
        with pytest.raises(FleetError, match="neither an IP address nor a host name"):
            init_certs(tmp_path / "z", FLEET, ["r1"], addresses=(address,))
    assert not (tmp_path / "z").exists()  # refused before anything was written
    made = init_certs(tmp_path / "w", FLEET, ["r1"], addresses=("laptop.local.", "a" * 63))
    assert made.ca.is_file()


def test_a_key_file_is_replaced_never_rewritten(tmp_path):
    """A key file that was there readable by others (0644), or a link to another file:
    the new key goes into a new 0600 file renamed over it, so the old file never holds it
    and the link's target is never written."""
    made = init_certs(tmp_path / "c", FLEET, ["r1"])
    old_key = made.key("ground")
    old_key.chmod(0o644)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.write_bytes(b"not a key")
    made.key("r1").unlink()
    made.key("r1").symlink_to(elsewhere)
    with old_key.open("rb") as before:  # the file as it was, whatever replaces its name
        old_bytes = old_key.read_bytes()
        init_certs(tmp_path / "c", FLEET, ["r1"], force=True)
        assert before.read() == old_bytes  # its inode never held the new key
    assert old_key.read_bytes() != old_bytes
    assert elsewhere.read_bytes() == b"not a key"
    assert not made.key("r1").is_symlink()
    for key in made.directory.glob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    assert sorted(p.name for p in made.directory.iterdir() if p.name.startswith(".")) == []


def test_the_ca_key_can_be_encrypted_with_a_passphrase(tmp_path, capsys):
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    from ground_station.cli import main

    secret = tmp_path / "ca-passphrase"
    secret.write_text("correct horse battery staple\n")
    argv = ["certs", "init", str(tmp_path / "c"), "--fleet-id", FLEET, "--robots", "r1",
            "--ca-passphrase-file", str(secret)]  # fmt: skip
    assert main(argv) == 0
    ca_key = (tmp_path / "c" / "ca.key").read_bytes()
    with pytest.raises(TypeError, match="encrypted"):
        load_pem_private_key(ca_key, None)
    assert load_pem_private_key(ca_key, b"correct horse battery staple") is not None
    # the leaves are not encrypted: the router and the clients load them as they are
    assert load_pem_private_key((tmp_path / "c" / "r1.key").read_bytes(), None) is not None
    secret.write_text("\n")
    assert main([*argv[:2], str(tmp_path / "d"), *argv[3:]]) == 2
    assert "first line of the CA passphrase file" in capsys.readouterr().err
    assert main([*argv[:-1], str(tmp_path / "missing")]) == 2
    assert "cannot read the CA passphrase file" in capsys.readouterr().err


def bounded(config):
    """The same client, but giving up after 1.5 s instead of waiting for ever (a refusal
    takes milliseconds; the client would retry it for ever)."""
    config["connect"]["timeout_ms"] = 1500
    return config


def test_clients_with_the_fleets_certificates_talk_through_the_tls_router(certs, tls_router):
    got = []
    with (
        FleetBus(secure_client_config_dict([tls_router], certs, "ground"), FLEET) as ground,
        FleetBus(secure_client_config_dict([tls_router], certs, "r1"), FLEET) as robot,
    ):  # fmt: skip
        ground.subscribe(ground.keys.robot_states, RobotState, lambda key, m: got.append(m))
        key = robot.keys.robot_state("r1")
        assert eventually(lambda: robot.publish(key, robot_state("r1")) or bool(got), 30.0)
    assert got[-1].robot_id == "r1"


def test_a_certificate_from_another_ca_is_refused(certs, tls_router, tmp_path):
    other = init_certs(tmp_path / "other", FLEET, ["r1"])  # the same names, another CA
    config = bounded(secure_client_config_dict([tls_router], other, "r1"))
    config["transport"]["link"]["tls"]["root_ca_certificate"] = str(certs.ca)  # trusts ours
    with pytest.raises(
        FleetError, match=r"no router took the session at tls/.* refused this client's certificate"
    ):
        FleetBus(config, FLEET).open()


def test_plain_tcp_to_the_tls_port_does_not_connect(certs, tls_router):
    plain = bounded(client_config_dict("local", ["tcp/" + tls_router.removeprefix("tls/")]))
    with pytest.raises(FleetError, match=r"no router took the session at tcp/.*refused the s"):
        FleetBus(plain, FLEET).open()
    # and after every refusal, the router still serves the fleet
    with FleetBus(secure_client_config_dict([tls_router], certs, "ground"), FLEET) as bus:
        assert bus.liveliness_present(bus.keys.alive_all) == []


def test_the_secure_profile_refuses_plain_endpoints_and_missing_files(certs, tmp_path):
    with pytest.raises(FleetError, match="tls/ endpoints only"):
        secure_client_config_dict(["tcp/127.0.0.1:7447"], certs, "r1")
    with pytest.raises(FleetError, match="certs init"):
        secure_client_config_dict(["tls/127.0.0.1:7447"], CertPaths(tmp_path), "r1")


@pytest.mark.parametrize(
    ("damage", "said"),
    [
        ("ca.pem", r"ca\.pem: not a PEM certificate \(NO_CERTIFICATE_OR_CRL_FOUND\)"),
        ("r1.pem", r"r1\.pem: not a PEM certificate"),
        ("r1.key", r"r1\.key: not the unencrypted private key of .*r1\.pem"),
        ("mismatch", r"r1\.key: not the unencrypted private key of .*r1\.pem \(KEY_VALUES_MISMATCH\)"),
        ("empty", r"r1\.key: not the unencrypted private key"),
        ("binary", r"ca\.pem: not a PEM certificate"),
    ],
)  # fmt: skip
def test_a_damaged_certificate_file_is_named_before_any_session_opens(
    certs, tmp_path, damage, said
):
    """Zenoh given a certificate it cannot read only fails to connect, again and again (an
    agent would wait for its router for ever): the file is named at once instead."""
    import shutil

    copy = CertPaths(tmp_path / "certs")
    shutil.copytree(certs.directory, copy.directory)
    match damage:
        case "mismatch":  # another party's key
            shutil.copy(copy.key("r2"), copy.key("r1"))
        case "empty":
            copy.key("r1").write_text("")
        case "binary":
            copy.ca.write_bytes(bytes(range(256)))
        case name:
            (copy.directory / name).write_text("garbage\n")
    with pytest.raises(FleetError, match=said):
        secure_client_config_dict(["tls/127.0.0.1:7447"], copy, "r1")
    if damage in ("ca.pem", "binary"):  # the router's check reads the same CA
        with pytest.raises(FleetError, match=r"ca\.pem: not a PEM certificate"):
            router_config_dict(["tls/127.0.0.1:0"], certs=copy)


# --- access control -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def acl_router(certs, tmp_path_factory):
    logs = tmp_path_factory.mktemp("acl-router")
    with tls_router_process(certs, logs, "--fleet-id", FLEET, "--robots", "r1,r2") as endpoint:
        yield endpoint


@pytest.fixture
def as_party(certs, acl_router):
    opened = []

    def make(identity):
        bus = FleetBus(secure_client_config_dict([acl_router], certs, identity), FLEET).open()
        opened.append(bus)
        return bus

    yield make
    for bus in opened:
        bus.close()


class Heard:
    """What a subscriber received, by stamp (the tests mark forgeries by their stamp)."""

    def __init__(self):
        self.messages = []

    def __call__(self, key, message):
        self.messages.append((key, message))

    def stamps(self, key=None):
        return {m.stamp_s for k, m in self.messages if key is None or k == key}


FORGED_S, BARRIER_S = 99.0, 2.0


def deny_then_barrier(heard, forge, allowed, barrier_key):
    """Send the forgeries, then an allowed message on the same key until it is heard: by
    then the forgeries would have been heard too, had the router let them through."""
    forge()
    assert eventually(lambda: allowed() or BARRIER_S in heard.stamps(barrier_key), 30.0)
    assert FORGED_S not in heard.stamps()


def test_a_robot_publishes_its_own_state_and_no_one_elses(as_party):
    ground, r1, r2 = as_party("ground"), as_party("r1"), as_party("r2")
    keys = ground.keys
    heard = Heard()
    ground.subscribe(keys.robot_states, RobotState, heard)
    own = keys.robot_state("r1")
    r1.declare_stream(own, RobotState)  # a declared publisher, as agents use: it sends only
    # once the router has told it of a listener, a notice the policy must let through
    assert eventually(lambda: r1.publish(own, robot_state("r1")) or len(heard.messages) >= 10)

    def forge():  # r1 posing as r2, through a session put and raw bytes
        r1.publish(keys.robot_state("r2"), robot_state("r2", stamp_s=FORGED_S))
        r1.put_raw(keys.robot_state("r2"), robot_state("r2", stamp_s=FORGED_S)
                   .model_dump_json().encode(), "application/json;RobotState")  # fmt: skip

    def allowed():
        r2.publish(keys.robot_state("r2"), robot_state("r2", stamp_s=BARRIER_S))

    deny_then_barrier(heard, forge, allowed, keys.robot_state("r2"))


def test_a_robot_hears_its_neighbours_and_asks_the_ground_station_for_the_mission(as_party):
    from fleet.messages import Mission
    from fleet.mission import load_mission

    ground, r1, r2 = as_party("ground"), as_party("r1"), as_party("r2")
    keys = ground.keys
    mission = load_mission("paper-case-1", 0.0)
    ground.serve(keys.mission, lambda payload: mission)
    heard = Heard()
    r2.subscribe(keys.robot_states, RobotState, heard, skip_key=keys.robot_state("r2"))
    r2.declare_stream(keys.robot_state("r2"), RobotState)
    r1.declare_stream(keys.robot_state("r1"), RobotState)  # a declared publisher, as agents use
    own = keys.robot_state("r1")
    assert eventually(lambda: r1.publish(own, robot_state("r1")) or len(heard.messages) >= 10)
    answers = []
    assert eventually(lambda: answers.extend(r2.query(keys.mission, Mission)[0]) or answers, 30.0)
    assert answers[0].mission_id == mission.mission_id
    seen = []
    r2.watch_liveliness(keys.alive_robots, lambda key, alive: seen.append((key, alive)))
    r1.declare_token(keys.alive_robot("r1"))
    assert eventually(lambda: (keys.alive_robot("r1"), True) in seen, 30.0)


def test_a_secure_ground_station_hosts_the_router_and_an_agent_joins_by_its_config(certs, tmp_path):
    """`ground-station run --router --profile secure`: the router it hosts enforces the
    policy for the mission's ring; an agent whose robot config says `profile = "secure"`
    joins with its own certificate and gets the mission, also when its own Zenoh file
    would make it a peer without a certificate (the secure settings win)."""
    from fleet.sim.distributed import motor_url

    secure = ["--profile", "secure", "--certs", str(certs.directory), "--fleet-id", FLEET]
    config = tmp_path / "r1.toml"
    url = motor_url("loopback", 1, (0.0, 0.0, 0.0), tmp_path / "r1.jsonl")
    with ChildGroup(tmp_path / "logs") as children:
        ground = children.start(
            "ground", command("ground_station.cli", "run", "paper-case-1", "--router",
                              "--listen", ANY_PORT_TLS, *secure),
        )  # fmt: skip
        endpoint = ground.wait_for_router(60.0)
        ground.wait_for_line("ground-station: ready", 60.0)
        _secure_agent_joins(certs, tmp_path, children, config, url, endpoint)


def _secure_agent_joins(certs, tmp_path, children, config, url, endpoint) -> None:
    from fleet.messages import Mission

    config.write_text(
        f'robot_id = "r1"\nfleet_id = "{FLEET}"\nmotor_controller = "{url}"\n'
        "initial_pose = [0.0, 0.0, 0.0]\n"
        f'[zenoh]\nprofile = "secure"\nconnect = ["{endpoint}"]\ncerts = "{certs.directory}"\n'
        'config_file = "zenoh-robot.json5"\n'
    )
    (tmp_path / "zenoh-robot.json5").write_text(
        '{mode: "peer", listen: {endpoints: ["tcp/127.0.0.1:0"]}, '
        "scouting: {multicast: {enabled: false}}, "
        "transport: {link: {tls: {enable_mtls: false}, tx: {lease: 2000}}}}"
    )
    agent = children.start("r1", command("robot_agent.cli", "--config", str(config)))
    agent.wait_for_line("robot-agent r1: connected", 60.0)
    with FleetBus(secure_client_config_dict([endpoint], certs, "r2"), FLEET) as robot:
        answers, _ = robot.query(robot.keys.mission, Mission)
        assert [m.mission_id for m in answers] == ["paper-case-1"]
        heard = Heard()
        robot.subscribe(robot.keys.robot_states, RobotState, heard)
        assert eventually(lambda: len(heard.messages) >= 10, 30.0)  # r1's, via the policy
    assert agent.alive()
    # r2 configured with r1's certificate (copied as r2's): it connects and hears the
    # fleet, but the router drops everything it publishes as r2; it says so and stops
    borrowed = tmp_path / "r2-certs"
    borrowed.mkdir()
    for name, source in (("ca.pem", certs.ca), ("r2.pem", certs.cert("r1")),
                         ("r2.key", certs.key("r1"))):  # fmt: skip
        (borrowed / name).write_bytes(source.read_bytes())
    (borrowed / "r2.key").chmod(0o600)
    wrong = tmp_path / "r2.toml"
    wrong.write_text(
        config.read_text().replace('"r1"', '"r2"').replace(str(certs.directory), str(borrowed))
        .replace("r1.jsonl", "r2.jsonl").replace("config_file", "# config_file")
    )  # fmt: skip
    impostor = children.start("r2", command("robot_agent.cli", "--config", str(wrong)))
    assert impostor.process.wait(60.0) == 2
    said = " ".join(impostor.lines)
    echo_s = f"{defaults.AGENT_STATE_ECHO_S:g} s"
    assert f"robot r2's own state did not come back through the router within {echo_s}" in said
    assert str(borrowed / "r2.pem") in said and "made for another robot" in said
    assert "robot-agent r2: connected" not in said
    assert agent.alive()


def test_the_routers_certificate_names_loopback_and_every_address_given(tmp_path, capsys):
    """The laptop's own commands dial tls/127.0.0.1: a CA made for the WLAN address must
    still let them in."""
    from cryptography import x509

    from ground_station.cli import main

    argv = ["certs", "init", str(tmp_path / "c"), "--fleet-id", FLEET, "--robots", "r1",
            "--address", "192.168.1.10", "--address", "laptop.local", "--address", "localhost"]  # fmt: skip
    assert main(argv) == 0
    assert "router for 127.0.0.1, localhost, 192.168.1.10, laptop.local," in capsys.readouterr().out
    router = x509.load_pem_x509_certificate((tmp_path / "c" / "router.pem").read_bytes())
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    ips = [str(ip) for ip in names.get_values_for_type(x509.IPAddress)]
    assert ips == ["127.0.0.1", "192.168.1.10"]
    assert names.get_values_for_type(x509.DNSName) == ["localhost", "laptop.local"]


def test_the_certs_and_router_commands_refuse_bad_robot_lists_with_one_line(tmp_path, capsys):
    from ground_station.cli import main

    for robots in ("r1,ground", ",", "R1"):
        with pytest.raises(SystemExit) as exit_:
            main(["certs", "init", str(tmp_path / "c"), "--fleet-id", FLEET, "--robots", robots])
        assert exit_.value.code == 2
        assert "argument --robots" in capsys.readouterr().err
    assert main(["router", "--robots", "r1"]) == 2  # no --certs: no policy to enforce
    assert "--robots is for the access policy (--certs DIR) or the thinned WLAN links" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "c").exists()


def test_a_tls_router_without_a_policy_is_refused_unless_said(certs, capsys):
    from ground_station.cli import main

    listen = ["router", "--listen", ANY_PORT_TLS]
    assert main([*listen, "--certs", str(certs.directory)]) == 2
    said = capsys.readouterr().err
    assert "without an access policy" in said and "--no-access-control" in said
    assert "--robots r1,r2" in said
    both = [*listen, "--certs", str(certs.directory), "--fleet-id", FLEET, "--robots", "r1"]
    assert main([*both, "--no-access-control"]) == 2
    assert "cannot go with --no-access-control" in capsys.readouterr().err
    assert main([*listen, "--no-access-control"]) == 2
    assert "is for a TLS router" in capsys.readouterr().err
    linked = [*both, "--connect", "tcp/127.0.0.1:7447"]  # a plain link around mutual TLS
    assert main(linked) == 2
    assert "--connect cannot link a TLS router" in capsys.readouterr().err


def test_a_plain_router_on_quic_carries_a_clients_messages_with_the_ca_alone(certs, tmp_path):
    """QUIC is TLS inside: `ground-station router --quic-certs` listens on quic/ with the
    router's certificate and asks no client for one; a client that has the CA talks to
    it. (The emulated WLAN runs put robots on such links: `fleet bench links`.)"""
    with ChildGroup(tmp_path) as children:
        router = children.start(
            "router", command("ground_station.cli", "router", "--listen", "quic/127.0.0.1:0",
                              "--quic-certs", str(certs.directory)),
        ).wait_for_router(60.0)  # fmt: skip
        assert router.startswith("quic/127.0.0.1:")
        got: list[RobotState] = []
        with (
            FleetBus(client_config_dict("local", [router], link_ca=certs.ca), FLEET) as sub,
            FleetBus(client_config_dict("local", [router], link_ca=certs.ca), FLEET) as pub,
        ):
            sub.subscribe(sub.keys.robot_state("r1"), RobotState, lambda k, m: got.append(m))
            key = pub.keys.robot_state("r1")
            # until the subscription has reached the router, a put finds no one
            assert eventually(lambda: pub.publish(key, robot_state("r1", seq=0)) or got, 10.0)
            for k in range(1, 101):
                pub.publish(key, robot_state("r1", seq=k, stamp_s=k))
            assert eventually(lambda: got[-1].seq == 100, 10.0)
        assert [m.seq for m in got if m.seq > 0] == list(range(1, 101))
        # without the CA a client cannot check the router's certificate: no session
        with pytest.raises(FleetError):
            FleetBus(client_config_dict("local", [router]) | {"connect": {
                "endpoints": [router], "timeout_ms": 2000}}, FLEET).open()  # fmt: skip


def test_quic_certs_are_for_a_plain_router(certs, tmp_path, capsys):
    from ground_station.cli import main

    argv = ["router", "--listen", "tls/127.0.0.1:0", "--certs", str(certs.directory),
            "--no-access-control", "--quic-certs", str(certs.directory)]  # fmt: skip
    assert main(argv) == 2
    assert "--quic-certs is for a plain router" in capsys.readouterr().err
