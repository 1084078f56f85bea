"""A small certificate authority for a lab: one CA, one certificate per host.

Every host (the rig, the inference machine, …) gets a certificate whose common name is its
role name — the zenoh access-control policy matches hosts by it — and whose subject
alternative names hold its addresses, so TLS can check the name it connects to. Keys are
P-256 EC, PKCS#8 PEM; certificates are valid for both server and client use (mutual TLS).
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

VALID_DAYS = 825


class CertError(ValueError):
    pass


@dataclass(frozen=True)
class HostFiles:
    name: str
    certificate: Path
    private_key: Path
    root_ca: Path


def _write_key(key, path: Path) -> None:
    path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))
    path.chmod(0o600)


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "HapticWorld lab"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def create_ca(out: Path, name: str = "hapticworld-lab-ca") -> tuple[Path, Path]:
    """ca.pem + ca.key in `out` (an existing CA is kept: it signs every host of the lab)."""
    out.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = out / "ca.pem", out / "ca.key"
    if cert_path.exists() and key_path.exists():
        return cert_path, key_path
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name(name)).issuer_name(_name(name))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(key, key_path)
    return cert_path, key_path


def _parse_address(value: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(value))
    except ValueError:
        if not value or " " in value:
            raise CertError(f"address {value!r}: expected an IP address or a DNS name") from None
        return x509.DNSName(value)


def create_host(out: Path, name: str, addresses: list[str]) -> HostFiles:
    """<name>.pem + <name>.key in `out`, signed by the lab CA there (created if missing)."""
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        raise CertError(f"host name {name!r}: use letters, digits, '-' or '_'")
    ca_cert_path, ca_key_path = create_ca(out)
    ca_cert = x509.load_pem_x509_certificate(ca_cert_path.read_bytes())
    ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
    sans = [_parse_address(a) for a in (addresses or [])] + [x509.DNSName(name)]
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name(name)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    cert_path, key_path = out / f"{name}.pem", out / f"{name}.key"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(key, key_path)
    return HostFiles(name, cert_path, key_path, ca_cert_path)
