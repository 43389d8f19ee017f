"""The secure profile's transport: the fleet's certificates, a router on TLS that requires
every client's certificate, and the clients it refuses. Real sessions on loopback."""

import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from tests_fleet_helpers import robot_state
from waiting import eventually

from fleet.bus import FleetBus
from fleet.errors import FleetError
from fleet.messages import RobotState
from fleet.sim.processes import ChildGroup, command, free_tcp_port
from fleet.zenoh_config import CertPaths, client_config_dict, secure_client_config_dict
from ground_station.certs import init_certs

FLEET = "sec"


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return init_certs(tmp_path_factory.mktemp("certs"), FLEET, ["r1", "r2"])


@pytest.fixture(scope="module")
def tls_router(certs, tmp_path_factory):
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    with ChildGroup(tmp_path_factory.mktemp("tls-router")) as children:
        children.start(
            "router", command("ground_station.cli", "router", "--listen", endpoint,
                              "--certs", str(certs.directory)),
        ).wait_for_line("router: ", 60.0)  # fmt: skip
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
    for key in certs.directory.glob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key


def test_init_refuses_to_replace_a_ca_and_bad_ids(certs, tmp_path):
    with pytest.raises(FleetError, match="would lock out every robot"):
        init_certs(certs.directory, FLEET, ["r1"])
    with pytest.raises(FleetError, match="reserved"):
        init_certs(tmp_path / "x", FLEET, ["r1", "monitor"])
    with pytest.raises(FleetError, match="repeat"):
        init_certs(tmp_path / "y", FLEET, ["r1", "r1"])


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


def test_a_client_without_a_certificate_is_refused(certs, tls_router):
    config = bounded(secure_client_config_dict([tls_router], certs, "r1"))
    tls = config["transport"]["link"]["tls"]
    del tls["connect_certificate"], tls["connect_private_key"]
    with pytest.raises(FleetError, match="cannot open a Zenoh session"):
        FleetBus(config, FLEET).open()


def test_a_certificate_from_another_ca_is_refused(certs, tls_router, tmp_path):
    other = init_certs(tmp_path / "other", FLEET, ["r1"])  # the same names, another CA
    config = bounded(secure_client_config_dict([tls_router], other, "r1"))
    config["transport"]["link"]["tls"]["root_ca_certificate"] = str(certs.ca)  # trusts ours
    with pytest.raises(FleetError, match="cannot open a Zenoh session"):
        FleetBus(config, FLEET).open()


def test_plain_tcp_to_the_tls_port_does_not_connect(certs, tls_router):
    plain = bounded(client_config_dict("local", ["tcp/" + tls_router.removeprefix("tls/")]))
    with pytest.raises(FleetError, match="cannot open a Zenoh session"):
        FleetBus(plain, FLEET).open()
    # and after every refusal, the router still serves the fleet
    with FleetBus(secure_client_config_dict([tls_router], certs, "monitor"), FLEET) as bus:
        assert bus.liveliness_present(bus.keys.alive_all) == []


def test_the_secure_profile_refuses_plain_endpoints_and_missing_files(certs, tmp_path):
    with pytest.raises(FleetError, match="tls/ endpoints only"):
        secure_client_config_dict(["tcp/127.0.0.1:7447"], certs, "r1")
    with pytest.raises(FleetError, match="certs init"):
        secure_client_config_dict(["tls/127.0.0.1:7447"], CertPaths(tmp_path), "r1")
