"""The Safe Maneuvering Zone: paper eqs (12)-(14) with SPEC section 4's fixes.

State in, state out: the stored closest impact C_OA (4.1), the engagement test
sigma_OA with the inside-the-circle rule and hysteresis (4.2), the side memory and
the avoidance target on the circle (4.3), and the wind gate for leaving (4.4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from smz_rover.core.angles import unwrap_towards, wrap

FloatArray = npt.NDArray[np.float64]

HALF_PI = 0.5 * math.pi
ACROSS_RAD = 0.75 * math.pi  # a reading this far round from C_OA is across the robot


@dataclass(frozen=True, slots=True)
class SmzState:
    has_impact: bool = False
    c_x: float = 0.0  # C_OA, planar frame
    c_y: float = 0.0
    c_bearing: float = 0.0  # bearing of C_OA relative to the heading when stored (b > 0: left)
    engaged: bool = False  # sigma_OA
    side: int = 0  # Sigma_OA: +1 obstacle kept on the left, -1 on the right, 0 not engaged
    phi_u: float = 0.0  # direction to C_OA, unbounded while engaged
    psi_oa_u: float = 0.0  # avoidance heading, unbounded while engaged (wind gate)
    unconfirmed_s: float = 0.0  # time since a reading last came near C_OA
    c_rover: bool = False  # C_OA is a point of another rover (core.fleet), not a sensor's
    c_moving: bool = False  # C_OA is a point of a tracked moving object (core.tracking)


@dataclass(frozen=True, slots=True)
class AvoidanceTarget:
    """Frenet errors w.r.t. the SMZ circle target (14), for the law of SPEC 3."""

    theta: float
    y1: float
    curvature: float
    psi_oa: float
    x: float  # the target point: the robot's projection on the circle
    y: float


def wound(psi_oa_u: float, psi_pf: float) -> bool:
    """The wind gate (SPEC 4.4): the unbounded avoidance heading psi_OA is more than pi/2
    from psi_PF, not yet unwound, so the SMZ stays engaged whatever the cone says."""
    return abs(psi_oa_u - psi_pf) > HALF_PI


def update_impact(
    state: SmzState,
    x: float,
    y: float,
    psi: float,
    bearing: float,
    distance: float,
    rover: bool = False,
    moving: bool = False,
) -> SmzState:
    """4.1: store the closest reading's impact when it is nearer than the stored C_OA.

    ``rover``: the reading is a point of another rover's disc (core.fleet). A stored
    point of a rover is where that rover was, not where it is: it is replaced by the
    closest reading of every step, nearer or not (side and winding are kept). So is a
    stored point of a tracked moving object (``moving``, core.tracking).
    """
    if not math.isfinite(distance) or distance < 0.0:
        return state
    if (
        state.has_impact
        and not (state.c_rover or state.c_moving)
        and distance >= math.hypot(state.c_x - x, state.c_y - y)
    ):
        return state
    return replace(_stored(state, x, y, psi, bearing, distance, rover), c_moving=moving)


def kept_side(
    state: SmzState,
    x: float,
    y: float,
    psi: float,
    bearings: FloatArray,
    distances: FloatArray,
    rover_from: int | None = None,
) -> FloatArray:
    """The distances 4.1 may take C_OA from while engaged: a sensor's reading across
    the robot from C_OA (more than ACROSS_RAD round from it) is inf. A rover's or a
    moving object's C_OA follows the nearest reading instead (``update_impact``).

    This is our addition to the paper. The rover keeps the obstacle on one side (4.3)
    and the wind gate counts its turns (4.4), which holds only while it follows one
    wall. Between two walls about 2 r_S apart (u-trap with r_S 3.79 m in its 8 m),
    or at a trap's mouth, both are about r_S away: taking whichever is nearer, C_OA
    swaps walls, the kept side turns psi_OA round by pi and the wind gate lets go,
    and the path leads back in. A concave corner turns C_OA by about pi/2 only. The
    wall across is not needed for safety: the safety filter checks every reading.
    """
    if (
        not state.engaged
        or not state.has_impact
        or state.c_rover
        or state.c_moving
        or not distances.size
    ):
        return distances
    c = math.atan2(state.c_y - y, state.c_x - x)
    across = np.abs(np.angle(np.exp(1j * (bearings + psi - c)))) > ACROSS_RAD
    if rover_from is not None:
        across[rover_from:] = False  # other rovers: as before (core.fleet)
    return np.where(across, np.inf, distances)


def confirm_impact(
    state: SmzState,
    x: float,
    y: float,
    psi: float,
    bearings: FloatArray,
    distances: FloatArray,
    dt: float,
    radius: float,
    expiry_s: float,
    rover_from: int | None = None,
) -> SmzState:
    """Expire a stored C_OA with no reading within ``radius`` (r_S) for ``expiry_s``.

    This is our addition to the paper.

    The paper keeps C_OA when its obstacle vanishes (Fig. 8f), and so do we for a
    while; but with the wind gate, a rover circling a point that is no longer there
    winds up forever and never leaves. Once expired, C_OA is replaced by the closest
    current reading (side and winding are kept: the Pledge count survives), or dropped
    when nothing is in view.
    """
    if not state.has_impact:
        return state
    if distances.size:
        # readings.to_world would build an (N, 2) array every tick; this stays 1-D.
        ang = bearings + psi
        gap = np.hypot(
            x + distances * np.cos(ang) - state.c_x, y + distances * np.sin(ang) - state.c_y
        )
        if float(gap.min()) <= radius:
            return state if state.unconfirmed_s == 0.0 else replace(state, unconfirmed_s=0.0)
    waited = state.unconfirmed_s + dt
    if waited < expiry_s:
        return replace(state, unconfirmed_s=waited)
    if not distances.size:
        return SmzState()
    k = int(np.argmin(distances))
    rover = rover_from is not None and k >= rover_from
    return _stored(state, x, y, psi, float(bearings[k]), float(distances[k]), rover)


def _stored(
    state: SmzState,
    x: float,
    y: float,
    psi: float,
    bearing: float,
    distance: float,
    rover: bool = False,
) -> SmzState:
    alpha = psi + bearing
    return replace(
        state,
        has_impact=True,
        c_x=x + distance * math.cos(alpha),
        c_y=y + distance * math.sin(alpha),
        c_bearing=wrap(bearing),
        unconfirmed_s=0.0,
        c_rover=rover,
    )


def engagement(
    state: SmzState,
    x: float,
    y: float,
    psi_pf: float,
    psi_f: float,
    r_s: float,
    hysteresis: float,
    side_hint: int = 0,
) -> tuple[SmzState, float, float]:
    """4.2-4.4: sigma_OA, side and the unbounded angles. Returns (state, D, phi).

    ``side_hint`` (+1 / -1, 0: none) overrides (13)'s side on engaging: behind a moving
    object's motion (core.moving.side_behind)."""
    if not state.has_impact:
        return state, math.inf, 0.0
    dx, dy = state.c_x - x, state.c_y - y
    dist = math.hypot(dx, dy)
    phi = math.atan2(dy, dx)
    if dist >= 2.0 * r_s:  # (12), first condition: avoidance ends at once
        if state.engaged:
            state = replace(state, engaged=False, side=0)
        return state, dist, phi
    beta = math.asin(r_s / dist) if dist > r_s else HALF_PI  # inside: headings going deeper
    if state.engaged and state.c_moving and side_hint and side_hint != state.side:
        # Engaged on the side ahead of a moving object (its motion was not yet known,
        # or it turned): cross to the side behind it, or the rover runs alongside it
        # and is led away (capture).
        psi_oa_u = unwrap_towards(phi - side_hint * HALF_PI, psi_f)
        state = replace(state, side=side_hint, psi_oa_u=psi_oa_u)
    if state.engaged:
        phi_u = state.phi_u + wrap(phi - state.phi_u)
        psi_oa_u = unwrap_towards(phi - state.side * HALF_PI, state.psi_oa_u)
        cone = abs(psi_pf - phi_u) <= beta + hysteresis
        # Pledge rule (SPEC 4.4, refined): measured from psi_PF, not psi_F(s). Far from
        # the path psi_PF = psi_F -+ theta_A (= pi/2): the cone only fails once psi_OA is
        # past psi_PF by the hysteresis, i.e. beyond the pi/2 gate round psi_F, so the
        # rover could never leave and orbited a thin wall for ever (sitl/soak/wall-orbit).
        wound_away = wound(psi_oa_u, psi_pf)
        if cone or wound_away:
            return replace(state, phi_u=phi_u, psi_oa_u=psi_oa_u), dist, phi
        return replace(state, engaged=False, side=0, phi_u=phi_u, psi_oa_u=psi_oa_u), dist, phi
    off = wrap(psi_pf - phi)
    if abs(off) > beta:  # (12), second condition: psi_PF misses the SMZ disc
        return state, dist, phi
    # (13); another rover is always kept on the left, i.e. both turn right (the
    # rule of the road): with (13), two rovers crossing each other's bows pick
    # mirrored sides, turn the same way in the world and run side by side for ever.
    side = 1 if state.c_bearing > 0.0 or state.c_rover else -1
    if side_hint and not state.c_rover:
        side = side_hint
    phi_u = psi_pf - off  # branch of phi nearest psi_PF
    psi_oa_u = unwrap_towards(phi - side * HALF_PI, psi_f)  # branch nearest psi_F(s)
    return replace(state, engaged=True, side=side, phi_u=phi_u, psi_oa_u=psi_oa_u), dist, phi


def avoidance_target(
    state: SmzState, x: float, y: float, psi: float, dist: float, phi: float, r_s: float
) -> AvoidanceTarget:
    """(14) in the frame of SPEC 4.3: the tangent of the SMZ circle around C_OA."""
    side = state.side
    psi_oa = phi - side * HALF_PI
    return AvoidanceTarget(
        theta=wrap(psi - psi_oa),
        y1=side * (r_s - dist),
        curvature=side / r_s,
        psi_oa=psi_oa,
        x=state.c_x - r_s * math.cos(phi),
        y=state.c_y - r_s * math.sin(phi),
    )
