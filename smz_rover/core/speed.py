"""Speed limits: each a small pure function, combined as a minimum in one place.

Modelled on Nav2's Regulated Pure Pursuit regulation functions: every heuristic maps
the cruise speed to a constrained one. A lower u_d only shrinks the SMZ's intrusion
(core.design), so every cap keeps the certificate.
"""

from __future__ import annotations

import math


def brake_speed(to_go_m: float, decel_m_s2: float) -> float:
    """The end-of-path brake (SPEC 3): sqrt(2 a d), the speed from which braking at a
    stops in the ``to_go_m`` left (inf: no end ahead)."""
    return math.sqrt(2.0 * decel_m_s2 * max(to_go_m, 0.0))


def speed_limit(cruise_m_s: float, brake_m_s: float, follow_m_s: float = math.inf) -> float:
    """The speed the law runs at: the cruise speed under the brake and the follow cap
    (core.fleet.follow_speed), whichever is lowest."""
    return min(cruise_m_s, brake_m_s, follow_m_s)
