"""Certificates of a fleet: one CA per fleet, one EC P-256 certificate per identity, and their checks.

An identity's certificate has ``CN = <name>``, the CA as issuer, ``basicConstraints CA:FALSE``,
``keyUsage digitalSignature``, ``extendedKeyUsage serverAuth, clientAuth`` (one certificate serves
both the listening and the connecting side of a link) and subject alternative names for the hosts the
identity listens on or is reached at: Zenoh checks the name of the endpoint against the SANs, not the
CN. Private keys are unencrypted PKCS#8 PEM files of mode 0600, and a key file that the group or
others may read is refused when it is loaded, as ssh refuses one: whoever can read it is the identity.
"""

from __future__ import annotations

import datetime as dt
import importlib
import ipaddress
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec


class _OnFirstUse:
    """A module imported when one of its names is first read: a node without keys never loads cryptography.

    cryptography's bindings cost an agent process about 6 MiB of RSS, and only `--keys` needs them.
    """

    def __init__(self, name: str) -> None:
        """`name`: the module to import on first use."""
        self._name = name
        self._module: ModuleType | None = None

    def __getattr__(self, attr: str) -> Any:
        if self._module is None:
            self._module = importlib.import_module(self._name)
        return getattr(self._module, attr)


if not TYPE_CHECKING:
    x509 = _OnFirstUse("cryptography.x509")
    ec = _OnFirstUse("cryptography.hazmat.primitives.asymmetric.ec")
hashes = _OnFirstUse("cryptography.hazmat.primitives.hashes")
serialization = _OnFirstUse("cryptography.hazmat.primitives.serialization")
oid = _OnFirstUse("cryptography.x509.oid")
exceptions = _OnFirstUse("cryptography.exceptions")

CA_DAYS = 3650
IDENTITY_DAYS = 825
KEY_MODE = 0o600


class KeysError(ValueError):
    """A key file, certificate or roster that cannot be used; the message names it and says why."""


@dataclass(frozen=True)
class Credentials:
    """A certificate and its private key as PEM bytes."""

    cert_pem: bytes
    key_pem: bytes


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _san(hosts: list[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _key_usage(ca: bool) -> x509.KeyUsage:
    """What a key may do: a CA's signs certificates (and CRLs) only, an identity's signs (TLS) only."""
    return x509.KeyUsage(
        digital_signature=not ca,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def make_ca(fleet: str, days: int = CA_DAYS) -> Credentials:
    """A self-signed CA for `fleet` (``CN = swarm-<fleet>-ca``) that may sign identities only."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(oid.NameOID.COMMON_NAME, f"swarm-{fleet}-ca")])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return Credentials(cert.public_bytes(serialization.Encoding.PEM), _key_pem(key))


def make_identity(ca: Credentials, name: str, hosts: list[str], days: int = IDENTITY_DAYS) -> Credentials:
    """A certificate with ``CN = name`` and SANs `hosts`, signed by `ca`."""
    usage = oid.ExtendedKeyUsageOID
    ca_cert = x509.load_pem_x509_certificate(ca.cert_pem)
    ca_key = serialization.load_pem_private_key(ca.key_pem, password=None)
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise KeysError("the fleet CA's key is not an EC key")
    if not hosts:
        raise KeysError(f"identity {name!r} needs at least one host name or IP for its certificate")
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(oid.NameOID.COMMON_NAME, name)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage([usage.SERVER_AUTH, usage.CLIENT_AUTH]), False)
        .add_extension(_san(hosts), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return Credentials(cert.public_bytes(serialization.Encoding.PEM), _key_pem(key))


def write_credentials(creds: Credentials, cert_path: Path, key_path: Path) -> None:
    """Write a certificate (mode 0644) and its key (mode 0600 from the start, never readable by others)."""
    for p in (cert_path, key_path):
        if p.exists():
            raise KeysError(f"{p} exists already: refusing to overwrite a key or certificate")
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, KEY_MODE)
    with os.fdopen(fd, "wb") as f:
        f.write(creds.key_pem)
    os.chmod(key_path, KEY_MODE)  # whatever the umask
    cert_path.write_bytes(creds.cert_pem)


def read_file(path: Path, what: str) -> bytes:
    """The bytes of `path`; KeysError naming the file if it is missing or unreadable."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise KeysError(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise KeysError(f"{what} {path} cannot be read: {exc.strerror}") from None


def check_key_mode(path: Path, what: str) -> None:
    """Refuse a private key file the group or others may read (mode & 0o077), naming the file and the fix.

    Another user of the machine who can read the file is the identity, so a node must not use it
    until its owner has made it theirs alone; a missing file is left to the reader to report.
    """
    try:
        mode = stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise KeysError(f"{what} {path} cannot be read: {exc.strerror}") from None
    if mode & 0o077:
        raise KeysError(
            f"{what} {path} has mode {mode:04o}: it is readable by others than its owner, and whoever reads "
            f"it is that identity. Refusing to use it; fix it with `chmod 600 {path}` (and make a new "
            "identity if others may have copied it)"
        )


def load_cert(path: Path, what: str) -> x509.Certificate:
    """The PEM certificate at `path`; KeysError naming `what` and the file if it cannot be had."""
    pem = read_file(path, what)
    try:
        return x509.load_pem_x509_certificate(pem)
    except ValueError:
        raise KeysError(f"{what} {path} is not a PEM certificate") from None


def common_name(cert: x509.Certificate) -> str | None:
    """The first CN of `cert`'s subject, or None."""
    cns = cert.subject.get_attributes_for_oid(oid.NameOID.COMMON_NAME)
    return str(cns[0].value) if cns else None


def check_identity(ca_path: Path, cert_path: Path, key_path: Path, name: str) -> x509.Certificate:
    """Refuse, naming the file and the reason, a certificate that would not make `name` a member.

    Checks: every file exists and reads; the certificate is signed by the CA at `ca_path` and valid
    now; its CN is `name`; it is not a CA itself; the private key is the certificate's and only its
    owner may read it (`check_key_mode`).
    """
    ca = load_cert(ca_path, "the fleet CA certificate")
    cert = load_cert(cert_path, f"the certificate of {name!r}")
    check_key_mode(key_path, f"the private key of {name!r}")
    key_pem = read_file(key_path, f"the private key of {name!r}")
    try:
        key = serialization.load_pem_private_key(key_pem, password=None)
    except (ValueError, TypeError):
        raise KeysError(f"the private key of {name!r} {key_path} is not an unencrypted PEM private key") from None
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, exceptions.InvalidSignature):
        raise KeysError(f"the certificate {cert_path} is not signed by the fleet CA {ca_path}") from None
    cn = common_name(cert)
    if cn != name:
        raise KeysError(f"the certificate {cert_path} is for CN={cn!r}, not for the identity {name!r}")
    now = _now()
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise KeysError(
            f"the certificate {cert_path} is valid from {cert.not_valid_before_utc:%Y-%m-%d} to "
            f"{cert.not_valid_after_utc:%Y-%m-%d}, not now"
        )
    try:
        if cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca:
            raise KeysError(f"the certificate {cert_path} is a CA certificate, not an identity's")
    except x509.ExtensionNotFound:
        pass
    pub = key.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    mine = cert.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    if pub != mine:
        raise KeysError(f"the private key {key_path} does not belong to the certificate {cert_path}")
    return cert
