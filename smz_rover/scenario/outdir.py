"""Output folders: made and proven writable before a run starts, not after it."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path as FsPath

from smz_rover.config import ConfigError


def ensure_out_dir(path: FsPath, flag: str = "--out") -> FsPath:
    """Create ``path`` (and its parents) and write a probe file into it; a folder that
    cannot be made or written is one ConfigError line (exit 2) naming the flag."""
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{flag} {path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".smz-rover-probe-", dir=path)
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ConfigError(f"{flag} {path}: cannot create or write the folder ({reason})") from None
    return path
