"""The modelled link between the simulated vehicle and whatever talks to it: a delay
on everything sent, and a cut (both ways) during a ``link_drop`` or a silent reboot.

The autopilot sends through it and asks it whether a message arrives; the fault
schedule (``faults.py``) switches its cut and its delay. Neither knows the other.
"""

from __future__ import annotations

from collections import deque
from typing import Any

MAVLinkMessage = Any  # pymavlink is untyped
Outgoing = tuple[int, MAVLinkMessage]  # (source component id, message)


class SimLink:
    """Outgoing messages, each due at its send time + ``tx_delay_s``; a cut link loses
    them (``cut_tx``) and what arrives (``cut_rx``)."""

    def __init__(self, tx_delay_s: float = 0.0) -> None:
        self.tx_delay_s = tx_delay_s  # extra latency of every outgoing message (sim seconds)
        self.cut = False
        self.cut_rx = 0  # messages lost to a cut link, each way
        self.cut_tx = 0
        self._outbox: deque[tuple[float, int, MAVLinkMessage]] = deque()

    def send(self, now: float, component: int, msg: MAVLinkMessage) -> None:
        if self.cut:
            self.cut_tx += 1
            return
        self._outbox.append((now + self.tx_delay_s, component, msg))

    def lose(self) -> bool:
        """Count a message sent on another path of the same cut link (True: lost)."""
        if self.cut:
            self.cut_tx += 1
        return self.cut

    def drain(self, now: float) -> list[Outgoing]:
        """Messages due to go out at ``now``, in order, as (source component, message)."""
        box = self._outbox
        if not box:
            return []
        if self.tx_delay_s <= 0.0:
            out = [(c, m) for _, c, m in box]
            box.clear()
            return out
        now += 1e-9
        out = []
        while box and box[0][0] <= now:
            _, c, m = box.popleft()
            out.append((c, m))
        return out

    def hears(self, msg: MAVLinkMessage) -> bool:
        """False for a message lost to a cut link. A lockstep TIMESYNC reply still
        passes: it is the simulation's clock, not traffic of the modelled link."""
        return not self.cut or (msg.get_type() == "TIMESYNC" and int(msg.tc1) != 0)

    def receive(self, msg: MAVLinkMessage) -> bool:
        """``hears``, counting what is lost."""
        if self.hears(msg):
            return True
        self.cut_rx += 1
        return False
