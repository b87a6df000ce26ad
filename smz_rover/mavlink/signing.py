"""MAVLink 2 signing keys: one file, 32 raw bytes or 64 hex digits.

The same file (and rules) for the service (``mavlink.signing_key_file``) and the
simulator (``--signing-key-file``). Make one with, e.g.,
``python3 -c "import secrets; print(secrets.token_hex(32))" > key`` and load the same
32 bytes into the autopilot (MAVProxy ``signing setup``, Mission Planner).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

KEY_BYTES = 32


def load_signing_key(path: str | Path) -> bytes:
    """The key in ``path``. Raises ValueError, one line without the path, when the
    file cannot be read or does not hold exactly 32 bytes (or 64 hex digits)."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read: {exc.strerror or exc}") from None
    text = raw.strip()
    key = raw
    if len(text) == 2 * KEY_BYTES:
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = raw
    if len(key) != KEY_BYTES:
        raise ValueError(
            f"needs {KEY_BYTES} bytes (or {2 * KEY_BYTES} hex digits), got {len(key)} bytes"
        )
    return key


def passphrase_key(passphrase: str) -> bytes:
    """The key MAVProxy's ``signing setup PASSPHRASE`` loads: SHA-256 of the text
    (``passphrase_to_key`` in MAVProxy/modules/mavproxy_signing.py)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def load_signing_passphrase(path: str | Path) -> bytes:
    """The key for the passphrase in ``path`` (the text, without its line ending).
    Raises ValueError, one line, when the file cannot be read or is empty."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text") from None
    passphrase = text.rstrip("\r\n")
    if not passphrase:
        raise ValueError("empty passphrase")
    if any(c.isspace() for c in passphrase):
        # mavproxy_signing.py cmd_signing_setup takes args[0]: a phrase with spaces
        # would be only its first word there, a different key than the whole text here.
        raise ValueError(
            "the passphrase has whitespace: MAVProxy's `signing setup` uses only its "
            "first word; use one word"
        )
    if not passphrase.isascii():
        raise ValueError("the passphrase is not ASCII (MAVProxy hashes it as ASCII)")
    return passphrase_key(passphrase)
