"""Other rovers as obstacles: their reported states become range impacts.

Pure: states and a time in, planar points out. Each neighbour is a disc of radius
``own footprint + its footprint`` around its position extrapolated over the
message's age: the SMZ keeps the rover's reference point B_S away from that disc,
so the two footprints stay B_S apart. The disc is sampled as the arc facing the
rover (what a lidar would see of it), at a spacing fine enough that no gap lets
the closest-impact rule (SPEC 4.1) aim between two points.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_EMPTY: FloatArray = np.zeros((0, 2))
ARC_SPACING_M = 0.05  # between impacts on a neighbour's disc
MAX_EXTRAPOLATION_S = 2.0  # never dead-reckon further than this, whatever max_age says
# No rover is this big: a larger footprint (a bug or a hostile state) would make
# _disc_arc build ~r/ARC_SPACING_M points in the tick, or overflow math.ceil.
MAX_FOOTPRINT_M = 100.0

# Following (our addition): behind a rover going the same way, slower.
FOLLOW_CONE = math.radians(30.0)  # it is ahead: within this of our heading
FOLLOW_SAME_WAY = 0.5  # cos of the largest angle between its velocity and our heading
FOLLOW_MIN_SPEED_M_S = 0.1  # slower than this it is an obstacle to go round (the SMZ)
FOLLOW_GAIN_PER_S = 0.5  # speed cap per metre of gap beyond the wanted one


@dataclass(frozen=True, slots=True)
class Neighbour:
    """Another rover's state, in the planar frame (x east, y north, psi from east, CCW)."""

    vehicle_id: str
    x: float
    y: float
    vx: float  # velocity, m/s, planar frame
    vy: float
    footprint_m: float
    stamp: float  # when the state was true, seconds on the fleet's shared clock


@dataclass(frozen=True, slots=True)
class FleetParams:
    own_footprint_m: float
    range_m: float  # neighbours whose predicted centre is farther are ignored
    max_age_s: float  # older states are ignored


def predicted_centre(n: Neighbour, now: float) -> tuple[float, float, float]:
    """(x, y, age): the neighbour's position dead-reckoned over its message's age.

    A stamp a little in the future (clock skew) counts as age 0: no extrapolation
    backwards. (One more than max_age_s ahead is refused by ``fresh``.)
    """
    age = max(now - n.stamp, 0.0)
    lead = min(age, MAX_EXTRAPOLATION_S)
    return n.x + n.vx * lead, n.y + n.vy * lead, age


def fresh(n: Neighbour, now: float, max_age_s: float) -> bool:
    """Neither too old nor from too far in the future: a clock that runs ahead would
    otherwise keep a rover that has gone silent in the readings for ever."""
    return -max_age_s <= now - n.stamp <= max_age_s


def usable(n: Neighbour) -> bool:
    values = (n.x, n.y, n.vx, n.vy, n.footprint_m, n.stamp)
    return all(math.isfinite(v) for v in values) and 0.0 <= n.footprint_m <= MAX_FOOTPRINT_M


def neighbour_impacts(
    x: float, y: float, neighbours: Iterable[Neighbour], now: float, params: FleetParams
) -> tuple[FloatArray, int]:
    """Impacts of every usable, fresh neighbour in range, and how many were used."""
    parts: list[FloatArray] = []
    for n in neighbours:
        if not usable(n):
            continue
        if not fresh(n, now, params.max_age_s):
            continue
        cx, cy, _ = predicted_centre(n, now)
        grown = params.own_footprint_m + n.footprint_m
        dx, dy = x - cx, y - cy
        dist = math.hypot(dx, dy)
        if dist - grown > params.range_m:
            continue
        parts.append(_disc_arc(cx, cy, grown, dx, dy, dist))
    if not parts:
        return _EMPTY, 0
    return (parts[0] if len(parts) == 1 else np.concatenate(parts)), len(parts)


def _disc_arc(cx: float, cy: float, radius: float, dx: float, dy: float, dist: float) -> FloatArray:
    """Points of the circle (cx, cy, radius) that face the point at (cx + dx, cy + dy).

    Outside the circle, the visible arc spans +-acos(radius / dist) around the
    direction to the observer; inside (footprints already overlapping) the whole
    circle is returned, so that the guard and the SMZ still see something nearby.
    """
    if radius <= 0.0:
        return np.array([[cx, cy]])
    toward = math.atan2(dy, dx) if dist > 0.0 else 0.0
    half = math.acos(radius / dist) if dist > radius else math.pi
    # An odd count puts a point exactly where the disc is nearest the rover.
    count = 2 * max(math.ceil(half * radius / ARC_SPACING_M), 1) + 1
    ang = toward + np.linspace(-half, half, count)
    return np.stack([cx + radius * np.cos(ang), cy + radius * np.sin(ang)], axis=1)


def follow_gap(r_s_m: float, safety_margin_m: float) -> float:
    """The gap kept behind a rover followed, edge to edge: 2 r_S + B_S, beyond the
    SMZ's reach (it engages within 2 r_S) by the clearance B_S."""
    return 2.0 * r_s_m + safety_margin_m


def follow_speed(
    x: float,
    y: float,
    psi: float,
    neighbours: Iterable[Neighbour],
    now: float,
    params: FleetParams,
    gap_m: float,
    cruise: float,
) -> float:
    """A cruise-speed cap behind a slower rover ahead that goes the same way.

    The SMZ contours an obstacle; it does not follow one. Behind a slower rover on
    the same path it would engage, go round, rejoin the path in front of it... or,
    as on a line, loop behind it again and again. So a rover ahead (within
    FOLLOW_CONE of our heading) moving our way keeps us at ``gap_m`` from its disc
    (edge to edge; the caller uses ``follow_gap``, beyond the SMZ's reach):
    u <= v_along + FOLLOW_GAIN_PER_S (gap - gap_m), never below 0. A rover that
    stops (slower than FOLLOW_MIN_SPEED_M_S) is not followed: the SMZ goes round it.
    A lower u_d only shrinks the SMZ's intrusion, so the certificate still holds.
    """
    cap = cruise
    cp, sp = math.cos(psi), math.sin(psi)
    for n in neighbours:
        if not usable(n):
            continue
        cx, cy, _ = predicted_centre(n, now)
        speed = math.hypot(n.vx, n.vy)
        if not fresh(n, now, params.max_age_s) or speed < FOLLOW_MIN_SPEED_M_S:
            continue
        dx, dy = cx - x, cy - y
        dist = math.hypot(dx, dy)
        if dist <= 0.0 or (dx * cp + dy * sp) < dist * math.cos(FOLLOW_CONE):
            continue  # not ahead
        along = n.vx * cp + n.vy * sp
        if along < FOLLOW_SAME_WAY * speed:
            continue  # crossing or coming towards us: the SMZ's business
        gap = dist - params.own_footprint_m - n.footprint_m
        cap = min(cap, follow_cap(along, gap, gap_m))
    return cap


def follow_cap(along_m_s: float, gap_m: float, wanted_gap_m: float) -> float:
    """u <= v_along + FOLLOW_GAIN_PER_S (gap - wanted gap), never below 0."""
    return max(along_m_s + FOLLOW_GAIN_PER_S * (gap_m - wanted_gap_m), 0.0)
