"""What the service leaves in its state directory: ``status.json``, and nothing else.

One small JSON document for an integrator (or a support engineer after the fact):
the service's ``status()`` (decision, mode, link, every counter) plus when it was
written, the pid, and whether the service was still running. It is replaced
atomically (a temporary file in the same directory, fsync, rename), so a reader
never sees half a file, and a power cut leaves the previous or the new one.

Written at start, every ``service.state_interval_s`` (30 s by default: about 3 KB a
write, light on an SD card) and at exit. ``"running": true`` in a file whose
``written_at`` is old means the service died without its exit path (SIGKILL, power).
The write happens in a worker thread (fsync on an SD card can take tens of ms; the
guidance loop must not wait for it). A failure is logged once and never stops the
service: an unwritable card must not keep the rover from stopping safely.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

STATUS_FILE = "status.json"
_TMP_FILE = ".status.json.tmp"  # fixed name: a crash mid-write leaves one file, not many
SCHEMA = 1


def _json_safe(value: Any) -> Any:
    """Non-finite floats as null (strict JSON), containers recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


class StateWriter:
    """Writes ``status.json`` into ``state_dir`` (created if missing, parents never)."""

    def __init__(
        self,
        state_dir: str,
        status: Callable[[], dict[str, Any]],
        log: logging.Logger | None = None,
    ) -> None:
        self.dir = Path(os.path.abspath(state_dir))
        self.path = self.dir / STATUS_FILE
        self._tmp = self.dir / _TMP_FILE
        self._status = status
        self._log = log or logging.getLogger(__name__)
        self._started = datetime.now(UTC).isoformat(timespec="seconds")
        self._t0 = time.monotonic()
        self._busy: asyncio.Future[bool] | None = None
        self._warned = False
        self.writes = 0
        self.failures = 0

    def document(self, running: bool, exit_code: int | None = None) -> dict[str, Any]:
        doc: dict[str, Any] = _json_safe(
            {
                "schema": SCHEMA,
                "written_at": datetime.now(UTC).isoformat(timespec="seconds"),
                "started_at": self._started,
                "uptime_s": round(time.monotonic() - self._t0, 1),
                "pid": os.getpid(),
                "running": running,
                "exit_code": exit_code,
                "status": self._status(),
            }
        )
        return doc

    def write(self, doc: dict[str, Any]) -> bool:
        """Replace status.json with ``doc``, atomically; False (logged once) on failure."""
        data = (json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()
        try:
            # Only the state directory itself, never its parents: it is systemd's
            # StateDirectory on a rover, a test's tmp dir elsewhere.
            with contextlib.suppress(FileExistsError):
                os.mkdir(self.dir, 0o750)
            fd = os.open(self._tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o640)
            try:
                os.write(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self.failures += 1
            if not self._warned:
                self._warned = True
                self._log.warning("cannot write %s (%s); carrying on without it", self.path, exc)
            return False
        self.writes += 1
        return True

    def save_soon(self) -> None:
        """Snapshot the status now (on the loop) and write it in a worker thread; a
        write still in flight (a slow card) makes this one a no-op."""
        if self._busy is not None and not self._busy.done():
            return
        doc = self.document(running=True)
        self._busy = asyncio.get_running_loop().run_in_executor(None, self.write, doc)

    async def save_final(self, exit_code: int) -> None:
        """The last word at exit: waits for any write in flight, then writes."""
        if self._busy is not None:
            with contextlib.suppress(Exception):
                await self._busy
        await asyncio.to_thread(self.write, self.document(running=False, exit_code=exit_code))
