"""Checks of a member's fleet credentials (``telemetry.tls``) before zenoh sees them.

zenoh itself reports a bad TLS file only as a session that does not open (or a link
that never comes up), long after start-up; a rover with the wrong certificate would
then drive without the fleet. So ``smz-rover run`` and ``check-config`` refuse, in
one line naming the field and the file (exit code 2): a file that is missing or
unreadable, a key that other users may read, a file that is not PEM of the right
kind, a key that is not the certificate's, a certificate not signed by the CA (from
another fleet), one that is expired or not yet valid, and a common name that is not
the member's id (zenoh's access control matches on it).
"""

from __future__ import annotations

import datetime
import json
import os
import stat
from pathlib import Path
from typing import Any

from smz_rover.config import Config, ConfigError, TlsConfig


def _read(field: str, path: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{field} = {path!r}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{field} = {path!r}: is a directory, not a file") from None
    except OSError as exc:
        raise ConfigError(f"{field} = {path!r}: cannot read: {exc.strerror or exc}") from None


def _private_enough(field: str, path: str) -> None:
    mode = stat.S_IMODE(os.stat(path).st_mode)
    if mode & 0o007:
        raise ConfigError(
            f"{field} = {path!r}: readable by other users (mode {mode:04o}); "
            f"chmod 600 it (owner: the service's user)"
        )


def common_name(cert: Any) -> str:
    from cryptography.x509.oid import NameOID

    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not names:
        return ""
    value = names[0].value
    return value if isinstance(value, str) else bytes(value).decode("utf-8", "replace")


def check_credentials(
    tls: TlsConfig,
    member_id: str,
    *,
    prefix: str = "telemetry.tls",
    now: datetime.datetime | None = None,
) -> None:
    """ConfigError (one line) unless ``tls`` is a usable credential set for ``member_id``."""
    try:
        from cryptography import x509
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives import serialization
    except ImportError:
        raise ConfigError(
            f"{prefix}: checking the credentials needs the cryptography package "
            "(pip install 'smz-rover[telemetry]')"
        ) from None
    ca_pem = _read(f"{prefix}.ca", tls.ca)
    cert_pem = _read(f"{prefix}.cert", tls.cert)
    key_pem = _read(f"{prefix}.key", tls.key)
    _private_enough(f"{prefix}.key", tls.key)
    try:
        ca = x509.load_pem_x509_certificate(ca_pem)
    except ValueError:
        raise ConfigError(f"{prefix}.ca = {tls.ca!r}: not a PEM certificate") from None
    try:
        cert = x509.load_pem_x509_certificate(cert_pem)
    except ValueError:
        raise ConfigError(f"{prefix}.cert = {tls.cert!r}: not a PEM certificate") from None
    try:
        key = serialization.load_pem_private_key(key_pem, password=None)
    except (ValueError, TypeError):
        # TypeError: an encrypted key (zenoh cannot use one either).
        raise ConfigError(
            f"{prefix}.key = {tls.key!r}: not an unencrypted PEM private key"
        ) from None
    if public_bytes(key.public_key()) != public_bytes(cert.public_key()):
        raise ConfigError(f"{prefix}.key = {tls.key!r}: is not the key of {tls.cert}")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise ConfigError(
            f"{prefix}.cert = {tls.cert!r}: not signed by the fleet CA {tls.ca} "
            f"(issuer {cert.issuer.rfc4514_string()!r})"
        ) from None
    now = now or datetime.datetime.now(datetime.UTC)
    for field, path, c in ((f"{prefix}.cert", tls.cert, cert), (f"{prefix}.ca", tls.ca, ca)):
        if now > c.not_valid_after_utc:
            raise ConfigError(f"{field} = {path!r}: expired on {c.not_valid_after_utc:%Y-%m-%d}")
        if now < c.not_valid_before_utc:
            raise ConfigError(
                f"{field} = {path!r}: not valid before {c.not_valid_before_utc:%Y-%m-%d %H:%M}Z"
            )
    cn = common_name(cert)
    if cn != member_id:
        raise ConfigError(
            f"{prefix}.cert = {tls.cert!r}: common name {cn!r} is not {member_id!r} "
            "(zenoh's access control knows a member by it)"
        )


def public_bytes(public_key: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    data: bytes = public_key.public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    return data


def fleet_security_warnings(cfg: Config) -> list[str]:
    """What ``check-config`` warns about: a fleet whose zenoh network lets anyone in.

    With ``telemetry.config_file`` (which wins over the other telemetry settings)
    the zenoh file is read with zenoh itself; a file zenoh refuses is a ConfigError.
    Its mutual TLS counts only on every link (``transport/link/protocols`` TLS/QUIC
    only), its access control only with ``default_permission: deny``."""
    if not cfg.fleet.enabled:
        return []
    t = cfg.telemetry
    if t.config_file:
        mtls, acl = _file_security(t.config_file)
        where = f"telemetry.config_file {t.config_file}"
    else:
        mtls, acl = t.tls is not None, t.access_control is not None
        where = "telemetry"
    missing = [name for name, on in (("mutual TLS", mtls), ("access control", acl)) if not on]
    if not missing:
        return []
    return [
        f"warning: fleet.enabled but {where} has no {' and no '.join(missing)}: any zenoh "
        "node that reaches the network can publish phantom rovers (docs/fleet.md, "
        "'Fleet security')"
    ]


def _file_security(path: str) -> tuple[bool, bool]:
    try:
        import zenoh
    except ImportError:
        raise ConfigError(
            f"telemetry.config_file = {path!r}: checking it needs eclipse-zenoh "
            "(pip install 'smz-rover[telemetry]')"
        ) from None
    try:
        conf = zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh.ZError (not an exception class one can name here)
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"telemetry.config_file = {path!r}: zenoh refuses it: {text}") from None

    def get(key: str) -> Any:
        try:
            return json.loads(conf.get_json(key))
        except Exception:
            return None

    # Every link TLS: zenoh's own default listener is plain TCP (tcp/[::]:7447 for a
    # router, tcp/[::]:0 for a peer), so only a protocol list without "tcp" shuts it.
    protocols = get("transport/link/protocols")
    tls_only = (
        isinstance(protocols, list)
        and bool(protocols)
        and all(p in ("tls", "quic") for p in protocols)
    )
    mtls = (
        tls_only
        and bool(get("transport/link/tls/enable_mtls"))
        and bool(get("transport/link/tls/root_ca_certificate"))
    )
    acl = bool(get("access_control/enabled")) and get("access_control/default_permission") == "deny"
    return mtls, acl
