"""Other rovers' telemetry states -> core.fleet neighbours, in this rover's frame.

The telemetry subscriber hands over validated JSON states (``north``, ``east``,
``v_ne``, ``footprint_m``, ``stamp``, ``origin``); this module only changes frames.
Every rover reports positions in its own local NED frame; when both rovers know
their frame's origin (GPS_GLOBAL_ORIGIN) the other's positions are shifted by the
offset between the two origins, so rovers with different EKF origins still agree.
Without origins, the frames are assumed to be the same (a simulator fleet, or
rovers given one origin): docs/fleet.md says so.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

from smz_rover.core.fleet import Neighbour
from smz_rover.service.sensing import Origin


def fleet_stamp(now: float, lockstep: bool) -> float:
    """The fleet's shared clock: the simulator's time in lockstep, else Unix time.

    Real rovers need their clocks synchronised (chrony/NTP, or GPS time) to within a
    fraction of max_age_s; a stamp from the future counts as age 0 (core.fleet).
    """
    return now if lockstep else time.time()


def to_neighbours(states: Iterable[dict[str, Any]], own_origin: Origin | None) -> list[Neighbour]:
    out = []
    for st in states:
        north, east = float(st["north"]), float(st["east"])
        their = st.get("origin")
        if own_origin is not None and their is not None:
            dn, de = own_origin.to_north_east(float(their[0]), float(their[1]))
            north, east = north + dn, east + de
        v = st.get("v_ne") or (0.0, 0.0)
        out.append(
            Neighbour(
                vehicle_id=str(st.get("vehicle_id", "")),
                x=east,
                y=north,
                vx=float(v[1]),
                vy=float(v[0]),
                footprint_m=float(st["footprint_m"]),
                stamp=float(st["stamp"]),
            )
        )
    return out
