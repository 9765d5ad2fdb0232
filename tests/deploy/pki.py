"""A throw-away PKI for the deployment tests, made with ``cryptography``.

One CA signs the router's, the vehicles' services' and the viewers'
certificates (ECDSA P-256, valid one day); a second, unrelated CA signs an
intruder's. The common name is the identity the router's access control knows
(``docker/zenohd.json5``: ``navkf-service-car1``, ``navkf-service-car2``,
``navkf-viewer``).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from navkf.config.zenoh import TlsFiles

__all__ = ["Authority", "Pki", "make_pki"]


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


@dataclass
class Authority:
    """A CA: its key, its certificate and the PEM file of the certificate."""

    key: ec.EllipticCurvePrivateKey
    cert: x509.Certificate
    pem: Path

    @classmethod
    def create(cls, folder: Path, common_name: str) -> Authority:
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(common_name))
            .issuer_name(_name(common_name))
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .sign(key, hashes.SHA256())
        )
        pem = folder / f"{common_name}.pem"
        pem.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        return cls(key, cert, pem)

    def issue(
        self,
        folder: Path,
        common_name: str,
        hosts: tuple[str, ...] = ("127.0.0.1", "localhost"),
        *,
        valid_days: float = 1.0,
    ) -> TlsFiles:
        """A leaf certificate for ``common_name`` naming ``hosts``; its files with this CA's."""
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        names: list[x509.GeneralName] = []
        for host in hosts:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                names.append(x509.DNSName(host))
        start = now - dt.timedelta(minutes=5)
        end = now + dt.timedelta(days=valid_days)
        if valid_days < 0:  # an expired certificate: valid for an hour, long ago
            start, end = end - dt.timedelta(hours=1), end
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(common_name))
            .issuer_name(self.cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(self.key, hashes.SHA256())
        )
        stem = folder / common_name
        cert_path = stem.with_name(f"{stem.name}.pem")
        key_path = stem.with_name(f"{stem.name}.key")
        cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        key_path.write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )
        key_path.chmod(0o600)
        return TlsFiles(self.pem, cert_path, key_path)


@dataclass
class Pki:
    ca: Authority
    router: TlsFiles
    service: TlsFiles
    """car1's service (CN navkf-service-car1: navkf/car1/** only)"""
    car2: TlsFiles
    """car2's service (CN navkf-service-car2)"""
    viewer: TlsFiles
    intruder: TlsFiles
    """signed by another CA; its root_ca is the intruder's own"""
    intruder_trusting_ours: TlsFiles
    """the intruder's certificate, but trusting our CA (so only the router can refuse it)"""
    expired_viewer: TlsFiles
    """a viewer certificate from our CA that expired yesterday"""


def make_pki(folder: Path, router_hosts: tuple[str, ...] = ("127.0.0.1", "localhost")) -> Pki:
    folder.mkdir(parents=True, exist_ok=True)
    ca = Authority.create(folder, "navkf-test-ca")
    rogue_dir = folder / "rogue"
    rogue_dir.mkdir(exist_ok=True)
    rogue = Authority.create(rogue_dir, "rogue-ca")
    intruder = rogue.issue(rogue_dir, "navkf-viewer")  # the right name, the wrong CA
    expired_dir = folder / "expired"
    expired_dir.mkdir(exist_ok=True)
    return Pki(
        ca=ca,
        router=ca.issue(folder, "navkf-router", router_hosts),
        service=ca.issue(folder, "navkf-service-car1"),
        car2=ca.issue(folder, "navkf-service-car2"),
        viewer=ca.issue(folder, "navkf-viewer"),
        intruder=intruder,
        intruder_trusting_ours=TlsFiles(ca.pem, intruder.cert, intruder.key),
        expired_viewer=ca.issue(expired_dir, "navkf-viewer", valid_days=-1.0),
    )
