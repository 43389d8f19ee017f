"""The fleet's certificates for the secure profile (`ground-station certs init`).

A fleet CA and X.509 v3 certificates signed by it, ECDSA P-256: the router's (serverAuth,
with a SAN for every address clients dial), and one per client (clientAuth, CN = its
id): the ground station, a read-only monitor and every robot. `ca.key` stays with the
operator (encrypted with a passphrase if given one); a robot gets `ca.pem` and its own
pair only. Keys are readable by their owner alone (0600) from the moment they exist,
as is `operator.secret`, which the live view's `clear`, `start` and `stop` ask for.
Uses the `cryptography` package (the `ground` extra).
"""

from __future__ import annotations

import datetime
import ipaddress
import re
from pathlib import Path
from typing import Any

from fleet.errors import FleetError
from fleet.keys import check_id
from fleet.output import output_folder, replace_file
from fleet.zenoh_config import CertPaths
from ground_station.operator_secret import SECRET_FILE, make_secret

CLIENTS = ("ground", "monitor")  # besides the robots
VALID_DAYS = 825  # the longest TLS clients accept for a leaf; rotate before then
DEFAULT_ADDRESSES = ("127.0.0.1", "localhost")


def _crypto() -> Any:
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise FleetError(
            "certs needs the cryptography package: install zenoh-fleet[ground] "
            "(in a checkout, uv sync installs it)"
        ) from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def read_passphrase(path: Path) -> bytes:
    """The CA key's passphrase from `path`: its first line as it is (spaces included),
    without the line's end."""
    try:
        text = path.read_bytes()
    except OSError as err:
        why = err.strerror or err
        raise FleetError(f"cannot read the CA passphrase file {path}: {why}") from None
    lines = text.splitlines()
    passphrase = lines[0] if lines else b""
    if not passphrase.strip():
        raise FleetError(f"the first line of the CA passphrase file {path} is empty")
    return passphrase


def init_certs(
    directory: Path, fleet_id: str, robots: list[str],
    addresses: tuple[str, ...] = DEFAULT_ADDRESSES, force: bool = False,
    ca_passphrase: bytes | None = None,
) -> CertPaths:  # fmt: skip
    """Make the CA and every certificate; refuses to overwrite a CA unless `force`.
    With `ca_passphrase`, `ca.key` is written encrypted with it."""
    x509, hashes, serialization, ec, eku, name_oid = _crypto()
    check_id(fleet_id, "fleet id")
    for robot_id in robots:
        check_id(robot_id, "robot id")
    if len(set(robots)) != len(robots):
        raise FleetError(f"robot ids repeat: {robots}")
    for address in addresses:
        check_address(address)
    certs = CertPaths(directory)
    if certs.ca.exists() and not force:
        raise FleetError(f"{certs.ca} exists: a new CA would lock out every robot (--force)")
    output_folder(directory, "certificate folder")
    now = datetime.datetime.now(datetime.UTC)

    def name(common: str) -> Any:
        return x509.Name([
            x509.NameAttribute(name_oid.ORGANIZATION_NAME, f"zenoh-fleet {fleet_id}"),
            x509.NameAttribute(name_oid.COMMON_NAME, common),
        ])  # fmt: skip

    def pem_key(key: Any, passphrase: bytes | None = None) -> bytes:
        encryption = (
            serialization.NoEncryption() if passphrase is None
            else serialization.BestAvailableEncryption(passphrase)
        )  # fmt: skip
        return key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, encryption
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name(f"zenoh-fleet {fleet_id} CA")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                          content_commitment=False, key_encipherment=False,
                          data_encipherment=False, key_agreement=False, encipher_only=False,
                          decipher_only=False),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )  # fmt: skip
    replace_file(certs.ca, ca.public_bytes(serialization.Encoding.PEM), mode=0o644)
    replace_file(directory / "ca.key", pem_key(ca_key, ca_passphrase))

    def leaf(common: str, usage: Any, sans: list[Any] | None) -> None:
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (
            x509.CertificateBuilder()
            .subject_name(name(common)).issuer_name(ca_name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        )  # fmt: skip
        if sans:
            builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        replace_file(certs.cert(common), cert.public_bytes(serialization.Encoding.PEM), 0o644)
        replace_file(certs.key(common), pem_key(key))

    leaf("router", eku.SERVER_AUTH, [_san(x509, address) for address in addresses])
    for client in (*CLIENTS, *robots):
        leaf(client, eku.CLIENT_AUTH, None)
    make_secret(directory / SECRET_FILE)  # the live view's, for clear, start and stop
    return certs


_LABEL = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?$")  # one part of a name


def check_address(address: str) -> str:
    """`address` if a client can dial the router by it: an IP address or a host name
    (`ground-station.local`), not an endpoint (`tcp/…:7447`) or a typo with spaces."""
    try:
        ipaddress.ip_address(address)
    except ValueError:
        labels = address.removesuffix(".").split(".")
        if not (0 < len(address) <= 253 and all(_LABEL.match(label) for label in labels)):
            raise FleetError(
                f"--address {address!r} is neither an IP address nor a host name "
                "(give 192.168.1.10 or laptop.local, without tcp/ or a port)"
            ) from None
    return address


def _san(x509: Any, address: str) -> Any:
    try:
        return x509.IPAddress(ipaddress.ip_address(address))
    except ValueError:
        return x509.DNSName(address)
