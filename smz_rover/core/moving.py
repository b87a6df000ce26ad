"""Moving objects (core.tracking) in the safety filter and the SMZ.

The filter keeps out of the region each object sweeps within the horizon: a capsule
from its centre now to its centre a horizon later, of the object's radius plus two
velocity standard deviations times the horizon (where the velocity estimate may be
wrong by). Wherever the object is over the horizon, it is inside its capsule, so a
trajectory that keeps B_S from the capsule keeps B_S from the object at every
instant of the horizon (conservative: the capsule ignores *when* the object is where).

The SMZ's radius grows with the closing speed: r_S is the distance the rover's turn
consumes at the cruise speed u_d; in the object's frame the rover approaches at the
closing speed v_c, and the same turn consumes v_c / u_d times as much, so
r_S' = r_S max(1, v_c / u_d) (capped at ``R_S_GROWTH_MAX``). The side is chosen behind
the object's motion: an object moving to the rover's left is kept on the rover's left
(the rover turns right, towards where the object comes from).

A slower object ahead going the rover's way (overtaking it) is followed, as core.fleet
follows a slower rover: the SMZ contours obstacles, it does not follow them, and behind
an object walking the path it would engage, go round, and re-engage behind it again
and again. ``follow_speed`` caps the cruise speed to keep the object's edge
2 r_S + B_S ahead (core.fleet.follow_gap), beyond the SMZ's reach; the rover yields
to it on its path and reaches the end behind it. A lower u_d only shrinks the SMZ's
intrusion (core.design), so the certificate holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from smz_rover.core.fleet import (
    FOLLOW_CONE,
    FOLLOW_MIN_SPEED_M_S,
    FOLLOW_SAME_WAY,
    follow_cap,
)
from smz_rover.core.smz import SmzState
from smz_rover.core.tracking import Movers

FloatArray = npt.NDArray[np.float64]

R_S_GROWTH_MAX = 2.5
_SIGMAS = 2.0


@dataclass(frozen=True, slots=True)
class Swept:
    """Capsules: segment (a, b) and radius, planar world frame."""

    ax: FloatArray
    ay: FloatArray
    bx: FloatArray
    by: FloatArray
    radius: FloatArray

    @property
    def size(self) -> int:
        return int(self.ax.shape[0])


def swept(movers: Movers, horizon_s: float) -> Swept:
    """The region each moving object sweeps within ``horizon_s``."""
    t = max(horizon_s, 0.0)
    return Swept(
        movers.cx,
        movers.cy,
        movers.cx + movers.vx * t,
        movers.cy + movers.vy * t,
        movers.radius + _SIGMAS * movers.sigma_v * t,
    )


def distance_to_swept(px: FloatArray, py: FloatArray, sw: Swept) -> FloatArray:
    """Distance from each point (n,) to each capsule (m,): an (n, m) array, 0 inside."""
    dx, dy = sw.bx - sw.ax, sw.by - sw.ay
    length2 = dx * dx + dy * dy
    rx = px[:, None] - sw.ax[None, :]
    ry = py[:, None] - sw.ay[None, :]
    t = np.clip((rx * dx + ry * dy) / np.where(length2 > 0.0, length2, 1.0), 0.0, 1.0)
    gap = np.hypot(rx - t * dx, ry - t * dy) - sw.radius
    out: FloatArray = np.maximum(gap, 0.0)
    return out


def nearest(movers: Movers, x: float, y: float) -> int:
    """Index of the moving object nearest (x, y); -1 if none."""
    if movers.size == 0:
        return -1
    return int(np.argmin(np.hypot(movers.cx - x, movers.cy - y)))


def closing_speed(movers: Movers, k: int, x: float, y: float, psi: float, u: float) -> float:
    """How fast the rover (at (x, y), heading psi, speed u) and object k approach."""
    dx, dy = movers.cx[k] - x, movers.cy[k] - y
    dist = math.hypot(dx, dy) or 1.0
    rel_x = u * math.cos(psi) - movers.vx[k]
    rel_y = u * math.sin(psi) - movers.vy[k]
    return float(rel_x * dx + rel_y * dy) / dist


def smz_radius(r_s: float, closing: float, cruise: float) -> float:
    """r_S' = r_S max(1, v_c / u_d), capped (module docstring)."""
    if cruise <= 0.0:
        return r_s
    return r_s * min(max(1.0, closing / cruise), R_S_GROWTH_MAX)


def side_behind(movers: Movers, k: int, psi: float, threshold_m_s: float) -> int:
    """+1: keep object k on the left (it moves to the left of direction psi), -1: on
    the right; 0 when it barely moves across psi (the path's direction: the rover's own
    heading swings while it avoids, and the side with it): slower across than the
    threshold, than half its speed, or than two of its velocity standard deviations."""
    lateral = float(-movers.vx[k] * math.sin(psi) + movers.vy[k] * math.cos(psi))
    speed = math.hypot(float(movers.vx[k]), float(movers.vy[k]))
    # Crossing, not along the path (head-on, overtaken: no side is behind it), and
    # beyond the estimate's own error.
    if abs(lateral) < max(threshold_m_s, 0.5 * speed, 2.0 * float(movers.sigma_v[k])):
        return 0
    return 1 if lateral > 0.0 else -1


SIDE_SPEED_M_S = 0.25  # slower across the rover's heading: (13)'s side


def smz_terms(
    smz: SmzState,
    movers: Movers,
    pose: tuple[float, float, float],
    psi_f: float,
    cruise: float,
    r_s: float,
) -> tuple[float, int]:
    """The SMZ radius and side hint for a stored C_OA on a moving object: (r_S', side
    hint, relative to the path's direction psi_f); r_S and no hint otherwise."""
    if not smz.has_impact or not smz.c_moving or movers.size == 0:
        return r_s, 0
    k = nearest(movers, smz.c_x, smz.c_y)
    if math.hypot(movers.cx[k] - smz.c_x, movers.cy[k] - smz.c_y) > movers.radius[k] + 0.5:
        return r_s, 0
    closing = closing_speed(movers, k, *pose, cruise)
    return smz_radius(r_s, closing, cruise), side_behind(movers, k, psi_f, SIDE_SPEED_M_S)


def follow_speed(
    movers: Movers, x: float, y: float, psi: float, gap_m: float, cruise: float
) -> float:
    """The cruise-speed cap behind a slower moving object ahead (within FOLLOW_CONE of
    the heading psi) going the same way (module docstring); ``cruise`` without one."""
    cap = cruise
    cp, sp = math.cos(psi), math.sin(psi)
    for k in range(movers.size):
        vx, vy = float(movers.vx[k]), float(movers.vy[k])
        speed = math.hypot(vx, vy)
        dx, dy = float(movers.cx[k]) - x, float(movers.cy[k]) - y
        dist = math.hypot(dx, dy)
        if speed < FOLLOW_MIN_SPEED_M_S or dist <= 0.0:
            continue
        if (dx * cp + dy * sp) < dist * math.cos(FOLLOW_CONE):
            continue  # not ahead
        along = vx * cp + vy * sp
        if along < FOLLOW_SAME_WAY * speed:
            continue  # crossing or coming towards us: the SMZ's business
        cap = min(cap, follow_cap(along, dist - float(movers.radius[k]), gap_m))
    return cap
