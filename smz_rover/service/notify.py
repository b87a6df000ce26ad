"""systemd's notify protocol, spoken directly: one datagram to $NOTIFY_SOCKET.

Small enough not to need a library: READY=1 once the autopilot link is up,
WATCHDOG=1 from the guidance loop, STATUS= text, STOPPING=1 on the way out.
"""

from __future__ import annotations

import math
import os
import socket
import time


class Notifier:
    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        path = env.get("NOTIFY_SOCKET", "")
        self._address: str | bytes | None = None
        if path.startswith("@"):  # abstract namespace socket
            self._address = "\0" + path[1:]
        elif path.startswith("/"):
            self._address = path
        self._sock: socket.socket | None = None
        if self._address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        self.watchdog_s: float | None = None
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_s = int(usec) / 1e6
        self.sent = 0
        self._last_watchdog_t = -math.inf

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        if self._sock is None or self._address is None:
            return False
        try:
            self._sock.sendto("\n".join(fields).encode(), self._address)
        except OSError:
            return False  # systemd gone or the queue full: never fatal for guidance
        self.sent += 1
        return True

    def watchdog(self, tick_period_s: float) -> None:
        """Called every tick: WATCHDOG=1 when it is due (systemd's watchdog is on)."""
        wd = self.watchdog_s
        if wd is None:
            return
        wall = time.monotonic()
        # Aim at a ping every wd/4, and never more than wd/4 + T/2 apart: with a plain
        # ">= wd/4" and wd/4 close to the tick period T, a tick that comes a little
        # early skips a whole period (2T apart), and one jittery tick more crosses
        # systemd's own "ping at least every WATCHDOG_USEC/2" advice.
        if wall - self._last_watchdog_t >= max(wd / 4 - tick_period_s / 2, 0.0):
            self.notify("WATCHDOG=1")
            self._last_watchdog_t = wall

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
