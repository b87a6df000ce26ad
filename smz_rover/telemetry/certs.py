"""Fleet credentials: a fleet CA and one key and certificate per rover, dashboard and router.

``smz-rover fleet-certs`` (docs/fleet.md, "Fleet security"). The certificate's common
name is the member's id: zenoh's access control matches subjects on it
(``cert_common_names``), and the service refuses a certificate whose common name is not
its ``vehicle_id``. Made with the ``cryptography`` package (no openssl binary): ECDSA
P-256 keys (rustls, zenoh's TLS, accepts them in PKCS#8), SHA-256 signatures.

Every file is written with mode 0600 and never overwritten without ``force``. An
existing CA in the directory is reused (never replaced, even with ``force``), so a
rover can be added to a fleet later; rotating the CA means a new directory.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from smz_rover.config import ConfigError
from smz_rover.telemetry.credentials import public_bytes

CA_NAME = "ca"
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
CA_DAYS = 3650
LEAF_DAYS = 730
_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")  # the config's vehicle_id rule


@dataclass(frozen=True)
class Member:
    name: str  # the certificate's common name
    role: str  # "rover", "dashboard" or "router" (for the report only)


def cert_path(out: Path, name: str) -> Path:
    return out / f"{name}.pem"


def key_path(out: Path, name: str) -> Path:
    return out / f"{name}.key"


def parse_ids(text: str, what: str) -> list[str]:
    ids = [s.strip() for s in text.split(",") if s.strip()]
    if not ids:
        raise ConfigError(f"{what} = {text!r}: needs at least one id")
    for i in ids:
        if not _ID.match(i):
            raise ConfigError(f"{what}: id {i!r} must be 1-64 of A-Z a-z 0-9 _ -")
    return ids


def members(rovers: Sequence[str], dashboards: Sequence[str], router: str | None) -> list[Member]:
    out = [Member(r, "rover") for r in rovers]
    out += [Member(d, "dashboard") for d in dashboards]
    if router is not None:
        out.append(Member(router, "router"))
    seen: set[str] = set()
    for m in out:
        if m.name == CA_NAME:
            raise ConfigError(f"{m.role} id {m.name!r}: reserved for the CA's files")
        if m.name in seen:
            raise ConfigError(f"{m.role} id {m.name!r}: appears twice")
        seen.add(m.name)
    return out


def _write_private(path: Path, data: bytes, force: bool) -> None:
    """Mode 0600 from creation (no window where the key is world-readable)."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    fd = os.open(path, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file overwritten with force keeps no old mode
        os.write(fd, data)
    finally:
        os.close(fd)


def make_fleet_certs(
    out: Path,
    rovers: Sequence[str],
    dashboards: Sequence[str] = (),
    *,
    router: str | None = None,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = LEAF_DAYS,
    force: bool = False,
    now: datetime.datetime | None = None,
) -> list[str]:
    """Write the CA (unless one is there) and each member's key and certificate.

    Returns one line per file written. Nothing is written when any member's file
    exists and ``force`` is off (a ConfigError names it)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    who = members(rovers, dashboards, router)
    if days < 1:
        raise ConfigError(f"--days = {days}: must be at least 1")
    if not hosts:
        raise ConfigError("--hosts: needs at least one name or address")
    sans: list[x509.GeneralName] = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    try:
        out.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        raise ConfigError(f"--out = {str(out)!r}: cannot create: {exc.strerror or exc}") from None
    if not force:
        for m in who:
            for p in (cert_path(out, m.name), key_path(out, m.name)):
                if p.exists():
                    raise ConfigError(f"{p}: exists (use --force to overwrite it)")
    now = now or datetime.datetime.now(datetime.UTC)
    written: list[str] = []
    ca_cert_file, ca_key_file = cert_path(out, CA_NAME), key_path(out, CA_NAME)
    if ca_cert_file.exists() or ca_key_file.exists():
        ca_cert, ca_key = _load_ca(ca_cert_file, ca_key_file)
        written.append(f"{ca_cert_file}: reused (CN {_common_name(ca_cert)})")
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_cn = f"smz-rover fleet CA {out.resolve().name}"
        ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ca_cn)])
        ski = x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key())
        ca_cert = (
            x509.CertificateBuilder()
            .subject_name(ca_name)
            .issuer_name(ca_name)
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=max(days, CA_DAYS)))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=False,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    key_cert_sign=True,
                    crl_sign=True,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(ski, critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        _write_private(ca_key_file, _key_pem(ca_key), force=False)
        _write_private(ca_cert_file, ca_cert.public_bytes(serialization.Encoding.PEM), False)
        written += [f"{ca_key_file}: CA key (keep it off the rovers)", f"{ca_cert_file}: CA"]
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    for m in who:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, m.name)]))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    key_cert_sign=False,
                    crl_sign=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            # Every member is both: a rover listens (peer mode) and connects.
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        _write_private(key_path(out, m.name), _key_pem(key), force)
        _write_private(cert_path(out, m.name), cert.public_bytes(serialization.Encoding.PEM), force)
        written.append(f"{cert_path(out, m.name)}, {key_path(out, m.name)}: {m.role} {m.name}")
    return written


def _key_pem(key: object) -> bytes:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    assert isinstance(key, ec.EllipticCurvePrivateKey)
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _common_name(cert: object) -> str:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    assert isinstance(cert, x509.Certificate)
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    value = names[0].value if names else ""
    return value if isinstance(value, str) else value.decode("utf-8", "replace")


def _load_ca(cert_file: Path, key_file: Path) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    try:
        cert = x509.load_pem_x509_certificate(cert_file.read_bytes())
        key = serialization.load_pem_private_key(key_file.read_bytes(), password=None)
    except OSError as exc:
        raise ConfigError(f"{exc.filename}: cannot read the CA: {exc.strerror}") from None
    except ValueError as exc:
        raise ConfigError(f"{cert_file}: not a usable CA certificate and key: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey) or (
        public_bytes(key.public_key()) != public_bytes(cert.public_key())
    ):
        raise ConfigError(f"{key_file}: is not the key of {cert_file}")
    return cert, key


def fleet_certs_command(args: argparse.Namespace) -> int:
    rovers = parse_ids(args.rovers, "--rovers")
    dashboards = parse_ids(args.dashboard, "--dashboard") if args.dashboard else []
    hosts = [h.strip() for h in args.hosts.split(",") if h.strip()]
    lines = make_fleet_certs(
        Path(args.out),
        rovers,
        dashboards,
        router=parse_ids(args.router, "--router")[0] if args.router else None,
        hosts=hosts,
        days=args.days,
        force=args.force,
    )
    for line in lines:
        print(line)
    return 0


def add_fleet_certs_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "fleet-certs",
        help="make a fleet CA and a key and certificate per rover, dashboard and router",
    )
    p.add_argument("--out", required=True, help="directory for the files (mode 0600 each)")
    p.add_argument("--rovers", required=True, help="comma-separated rover ids (vehicle_id)")
    p.add_argument("--dashboard", default="", help="comma-separated dashboard names")
    p.add_argument(
        "--router",
        default="",
        help="also a certificate for the fleet's zenoh router, with this name (e.g. router)",
    )
    p.add_argument(
        "--hosts",
        default=",".join(DEFAULT_HOSTS),
        help="DNS names / IPs the certificates are valid for, comma-separated "
        "(the router's and listening rovers' addresses; default: localhost,127.0.0.1)",
    )
    p.add_argument("--days", type=int, default=LEAF_DAYS, help="validity of each certificate")
    p.add_argument("--force", action="store_true", help="overwrite existing member files")
    p.set_defaults(handler=fleet_certs_command)
