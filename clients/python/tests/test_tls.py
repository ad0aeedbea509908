"""HTTPS with a private CA made in the test, and mutual TLS with a client certificate."""

from __future__ import annotations

import datetime
import ipaddress
import tempfile
from pathlib import Path
from typing import Iterator, Tuple

import pytest

from conftest import LoreServer, eth80_files
from lore_client import Client, TransportError

pytest.importorskip("cryptography", reason="the TLS tests make their certificates with `cryptography`")
from cryptography import x509  # noqa: E402
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402


def _write_key(key: ec.EllipticCurvePrivateKey, path: Path) -> None:
    path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )


def _cert(
    subject: str,
    key: ec.EllipticCurvePrivateKey,
    issuer: str,
    issuer_key: ec.EllipticCurvePrivateKey,
    *,
    ca: bool,
    server: bool = False,
) -> x509.Certificate:
    now = datetime.datetime.now(datetime.timezone.utc)
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
        .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer)]))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if ca:
        builder = builder.add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
    elif server:
        builder = builder.add_extension(
            x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
            ),
            critical=False,
        ).add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
    else:
        builder = builder.add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
        )
    return builder.sign(issuer_key, hashes.SHA256())


def _pem(cert: x509.Certificate, path: Path) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


@pytest.fixture(scope="module")
def pki() -> Path:
    """A CA, a server certificate for 127.0.0.1, and a client certificate for CN=arm-9."""
    folder = Path(tempfile.mkdtemp(prefix="lore-py-tls-"))
    ca_key = ec.generate_private_key(ec.SECP256R1())
    _pem(_cert("lore test CA", ca_key, "lore test CA", ca_key, ca=True), folder / "ca.pem")
    for name, cn, server in (("server", "localhost", True), ("client", "arm-9", False)):
        key = ec.generate_private_key(ec.SECP256R1())
        _write_key(key, folder / f"{name}-key.pem")
        _pem(_cert(cn, key, "lore test CA", ca_key, ca=False, server=server), folder / f"{name}.pem")
    (folder / "keys.toml").write_text('[[client]]\nsubject = "CN=arm-9"\nrole = "robot"\n')
    return folder


@pytest.fixture(scope="module")
def tls_server(pki: Path) -> Iterator[Tuple[LoreServer, Path]]:
    lore = LoreServer(
        [
            "--tls-cert", str(pki / "server.pem"),
            "--tls-key", str(pki / "server-key.pem"),
            "--tls-client-ca", str(pki / "ca.pem"),
            "--tls-client-auth", "optional",
            "--api-keys", str(pki / "keys.toml"),
        ],
        tls_ca=pki / "ca.pem",
    )
    yield lore, pki
    lore.stop()


def test_https_with_the_private_ca(tls_server: Tuple[LoreServer, Path]) -> None:
    lore, pki = tls_server
    assert lore.url.startswith("https://")
    with Client(lore.url, ca_cert=pki / "ca.pem") as client:
        assert client.health().status == "ok"
        assert client.ready().status == "ready"


def test_untrusted_or_plain_connections_fail(tls_server: Tuple[LoreServer, Path]) -> None:
    lore, _ = tls_server
    with Client(lore.url, timeout=5) as client:  # system roots do not know the test CA
        with pytest.raises(TransportError):
            client.health()
    with Client(lore.url.replace("https://", "http://"), timeout=5) as client:
        with pytest.raises(TransportError):
            client.health()


def test_client_certificate_is_an_identity(tls_server: Tuple[LoreServer, Path]) -> None:
    lore, pki = tls_server
    with Client(lore.url, ca_cert=pki / "ca.pem", client_cert=(pki / "client.pem", pki / "client-key.pem")) as robot:
        me = robot.whoami()
        assert me.role == "robot" and me.authenticated
        with pytest.raises(Exception) as refused:
            robot.learn("cup", "cup1", eth80_files("cup", "cup1")[:1])
        assert getattr(refused.value, "code", None) == "forbidden"
    with Client(lore.url, ca_cert=pki / "ca.pem") as anonymous:
        with pytest.raises(Exception) as refused:
            anonymous.whoami()
        assert getattr(refused.value, "code", None) == "unauthenticated"
