"""A ``.tlog`` of every MAVLink frame a link sends and receives, off the caller's path.

The format is the one MAVProxy writes and pymavlink's ``mavutil.mavlogfile`` reads
(``mavlogdump.py``, MAVExplorer): per frame, an 8-byte big-endian uint64 of
microseconds since the Unix epoch, then the frame's bytes as they were on the wire.
MAVProxy puts the number of the link a frame came in on in the bottom 2 bits of the
stamp (``master.linknum``: 0 for its first link), and 3 for every frame it sent
(``master_callback`` and ``master_send_callback`` in MAVProxy/modules/mavproxy_link.py);
pymavlink's reader exposes them as ``msg._link`` (``tusec & 0x3`` in
``mavlogfile.pre_message``). So does this recorder: 0 for frames received from the
autopilot's link, 1 for those of a second link (the lidar bridge's), 3 for sent ones.

``record`` is called on the event loop for every frame: it stamps the frame and
appends it to a bounded deque, nothing else. A writer thread drains the deque into a
buffered file (flushed every drain, never fsynced: an SD card's fsync can take tens
of ms) and rotates it by size: ``flight.tlog`` becomes ``flight.1.tlog``, the older
ones shift up, and more than ``keep`` are deleted. A full deque (a stalled card)
drops the newest frames and counts them; a write error is logged once and recording
stops, guidance carries on.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import BinaryIO

LINK_RECEIVED = 0  # received on the autopilot's link (MAVProxy's first link)
LINK_SECOND = 1  # received on a second link (sensors.lidar.endpoint)
LINK_SENT = 3  # as MAVProxy marks what it sent, on any link
_STAMP = struct.Struct(">Q")
QUEUE_FRAMES = 8192  # about 2 s of a busy 921600 baud link
_WRITE_BUFFER = 64 * 1024
_DRAIN_EVERY_S = 0.2


def rotated_name(path: str, n: int) -> str:
    """``dir/flight.tlog`` -> ``dir/flight.<n>.tlog`` (the extension stays last, so
    file dialogs that filter on ``*.tlog`` still show the old ones)."""
    stem, ext = os.path.splitext(path)
    return f"{stem}.{n}{ext}"


def rotate(path: str, keep: int) -> None:
    """Shift ``path`` to ``.1``, ``.1`` to ``.2``, ...; delete what is beyond ``keep``."""
    with contextlib.suppress(FileNotFoundError):
        os.remove(rotated_name(path, keep))
    for n in range(keep - 1, 0, -1):
        with contextlib.suppress(FileNotFoundError):
            os.rename(rotated_name(path, n), rotated_name(path, n + 1))
    with contextlib.suppress(FileNotFoundError):
        os.rename(path, rotated_name(path, 1))


@dataclass
class TlogStats:
    frames: int = 0  # written
    dropped: int = 0  # the queue was full
    bytes: int = 0
    rotations: int = 0
    errors: int = 0


class TlogRecorder:
    """Stamps frames on the caller's thread, writes them on its own."""

    def __init__(
        self,
        path: str,
        *,
        max_bytes: int,
        keep: int,
        clock_us: Callable[[], int] | None = None,
        queue_frames: int = QUEUE_FRAMES,
        logger: logging.Logger | None = None,
    ) -> None:
        self.path = path
        self.max_bytes = max_bytes
        self.keep = keep
        self._clock_us = clock_us or (lambda: time.time_ns() // 1000)
        self._queue: collections.deque[bytes] = collections.deque()
        self._limit = queue_frames
        self._last_stamp = 0
        self.stats = TlogStats()
        self._log = logger or logging.getLogger(__name__)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._file: BinaryIO | None = None

    # -- the caller's side (the event loop) -------------------------------------------

    def record(self, frame: bytes, sent: bool) -> None:
        """One frame as it went out (``sent``) or came in on the autopilot's link.
        Never blocks, never raises."""
        self._record(frame, LINK_SENT if sent else LINK_RECEIVED)

    def record_second(self, frame: bytes, sent: bool) -> None:
        """The same for a second link: what it received is marked link 1."""
        self._record(frame, LINK_SENT if sent else LINK_SECOND)

    def _record(self, frame: bytes, link: int) -> None:
        if len(self._queue) >= self._limit:
            self.stats.dropped += 1
            return
        base = max(self._clock_us() & ~3, self._last_stamp & ~3)
        stamp = base | link
        if stamp < self._last_stamp:  # a received frame after a sent one in the same 4 us
            stamp = (base + 4) | link
        self._last_stamp = stamp
        self._queue.append(_STAMP.pack(stamp) + frame)
        if len(self._queue) == self._limit // 2:
            self._wake.set()

    # -- lifecycle ----------------------------------------------------------------------

    def start(self) -> bool:
        """Open the file (rotating a previous run's away) and start the writer; False,
        logged, when the file cannot be opened."""
        try:
            os.makedirs(os.path.dirname(self.path) or ".", exist_ok=True)
            if os.path.exists(self.path) and os.path.getsize(self.path) > 0:
                rotate(self.path, self.keep)  # never overwrite the last run's log
            self._file = open(self.path, "ab", buffering=_WRITE_BUFFER)  # noqa: SIM115
        except OSError as exc:
            self.stats.errors += 1
            self._log.error("tlog: cannot open %s (%s); not recording", self.path, exc)
            return False
        self._thread = threading.Thread(target=self._run, name="smz-tlog", daemon=True)
        self._thread.start()
        self._log.info("tlog: recording MAVLink to %s", self.path)
        return True

    def close(self) -> None:
        """Write what is queued and close the file; idempotent."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None

    # -- the writer thread -----------------------------------------------------------------

    def _run(self) -> None:
        while True:
            self._wake.wait(_DRAIN_EVERY_S)
            self._wake.clear()
            stopping = self._stop.is_set()
            if not self._drain():
                return
            if stopping:
                self._close_file()
                return

    def _drain(self) -> bool:
        fh = self._file
        if fh is None:
            return False
        try:
            while self._queue:
                try:
                    record = self._queue.popleft()
                except IndexError:
                    break
                fh.write(record)
                self.stats.frames += 1
                self.stats.bytes += len(record)
                if fh.tell() >= self.max_bytes:
                    fh = self._rotate()
            fh.flush()
        except OSError as exc:
            self.stats.errors += 1
            self._log.error("tlog: writing %s failed (%s); recording stops", self.path, exc)
            self._close_file()
            return False
        return True

    def _rotate(self) -> BinaryIO:
        self._close_file()
        rotate(self.path, self.keep)
        self.stats.rotations += 1
        fh = open(self.path, "ab", buffering=_WRITE_BUFFER)  # noqa: SIM115
        self._file = fh
        return fh

    def _close_file(self) -> None:
        fh, self._file = self._file, None
        if fh is not None:
            with contextlib.suppress(OSError):
                fh.close()
