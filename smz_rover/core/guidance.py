"""One guidance step: state + pose + range readings + dt in, command out.

Pure: no I/O, no clocks. Poses and readings are in the planar frame of SPEC
section 1 (x east, y north, psi counter-clockwise from east; reading bearings
relative to the heading, positive to the left). The service converts at its boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from smz_rover.core.angles import wrap
from smz_rover.core.law import saturated_law, wheel_speeds
from smz_rover.core.moving import R_S_GROWTH_MAX, smz_terms
from smz_rover.core.params import GuidanceParams
from smz_rover.core.path import Path
from smz_rover.core.safety import SafetyState, Shadows, filter_command, shadows
from smz_rover.core.smz import (
    SmzState,
    avoidance_target,
    confirm_impact,
    engagement,
    update_impact,
)
from smz_rover.core.tracking import Tracks, track_readings

FloatArray = npt.NDArray[np.float64]

TARGET_PATH = "path"
TARGET_AVOID = "avoid"
TARGET_NONE = "none"


@dataclass(frozen=True, slots=True)
class Pose:
    x: float  # east, m
    y: float  # north, m
    psi: float  # rad, counter-clockwise from east


@dataclass(frozen=True, slots=True)
class GuidanceState:
    s: float  # virtual target abscissa on the path
    smz: SmzState = field(default_factory=SmzState)
    reached: bool = False
    safety: SafetyState = field(default_factory=SafetyState)  # the filter's last command
    tracks: Tracks = field(default_factory=Tracks)  # moving objects (core.tracking)


@dataclass(frozen=True, slots=True)
class Command:
    """The setpoint and the diagnostics a dashboard wants (planar frame)."""

    u: float
    r: float
    w_left: float
    w_right: float
    target: str  # TARGET_PATH, TARGET_AVOID, or TARGET_NONE once the end is reached
    target_x: float
    target_y: float
    s: float
    s1: float
    y1: float
    theta: float
    delta: float
    psi_pf: float  # path-following heading reference (6), unbounded
    c_oa: tuple[float, float] | None
    side: int
    r_s: float
    sigma_oa: bool
    smz_distance: float  # |P - C_OA| (inf without a stored impact)
    reached: bool
    filtered: bool = False  # the safety filter changed the request (core.safety)
    certified: bool = True  # False: no command was admissible, the backup went out
    predicted_clearance: float = math.inf  # of the issued command's trajectory


def initial_state(path: Path, pose: Pose) -> GuidanceState:
    """Start the virtual target at the path point closest to the robot."""
    return GuidanceState(s=path.closest_s(pose.x, pose.y))


def step(
    params: GuidanceParams,
    path: Path,
    state: GuidanceState,
    pose: Pose,
    bearings: FloatArray,
    distances: FloatArray,
    dt: float,
    rover_from: int | None = None,
    *,
    sectors: Shadows | None = None,
    velocity: tuple[float, float] | None = None,
    dead_time_s: float | None = None,
) -> tuple[GuidanceState, Command]:
    """Advance the guidance by dt seconds. ``bearings``/``distances`` are the readings;
    those from index ``rover_from`` on are points of other rovers (core.fleet).

    ``sectors``: the readings' shadows for the safety filter (each sector at its own
    scan's origin and width); without them the filter takes the readings as rays from
    the current pose. ``velocity``: the rover's (u, r); without it, the last command.
    ``dead_time_s``: from the pose's instant to the command acting (pose age + link
    delay); without it, T_lag."""
    vehicle, gains, r_s = params.vehicle, params.gains, params.r_s_m
    x, y, psi = pose.x, pose.y, pose.psi

    # Frenet errors w.r.t. the path target p(s) (SPEC 2).
    p = path.point(state.s)
    ct, st = math.cos(p.psi_f), math.sin(p.psi_f)
    ex, ey = x - p.x, y - p.y
    s1 = ex * ct + ey * st
    y1 = -ex * st + ey * ct
    theta = wrap(psi - p.psi_f)

    # End of an open path: slow down to stop at the last waypoint (SPEC 3).
    cruise = gains.cruise_speed_m_s
    smz = state.smz
    law_s1, law_y1, law_theta, law_psi_f = s1, y1, theta, p.psi_f
    past_end = False
    if not path.closed:
        end = path.point(path.length)
        tol = gains.goal_tolerance_m
        # Reached: at the last waypoint, or level with it and within r_S of it once the
        # virtual target is there (beside it, e.g. after avoiding something at the goal:
        # the brake below would otherwise hold the rover still for ever, never "reached").
        # (Within r_S of the end itself: |y1| <= r_S alone took a rover 5 m past the goal,
        # on the far side of a wall, for "reached" in corridor-narrow.)
        level = state.s >= path.length and s1 >= -tol and math.hypot(x - end.x, y - end.y) <= r_s
        reached = state.reached or level or math.hypot(x - end.x, y - end.y) <= tol
        # Not only the projection on the path: beside the end (avoiding), s + s1 reaches
        # the length with the rover metres off the path, and a zero cruise froze it there
        # for ever; so the cross-track error counts too (refines SPEC 3, end of path).
        # Not the distance to the end: past the end that would drive on, away from it.
        to_go = max(path.length - (state.s + s1), abs(y1))
        if state.s >= path.length and s1 > tol:
            # Past the end (an avoidance carried the rover beyond the goal): the target
            # cannot move back, and the law only ever drives along the path's direction,
            # so the rover would creep away. Follow the end's tangent reversed instead
            # (the same Frenet errors in a frame turned by pi), back to the last waypoint.
            past_end = True
            law_s1, law_y1, law_theta, law_psi_f = (
                -s1,
                -y1,
                wrap(theta - math.pi),
                p.psi_f + math.pi,
            )
            to_go = math.hypot(s1, y1)
        cruise = min(cruise, math.sqrt(2.0 * gains.brake_decel_m_s2 * max(to_go, 0.0)))
    else:
        reached = False

    curvature = 0.0 if past_end else p.curvature  # the end's tangent is straight
    pf = saturated_law(law_s1, law_y1, law_theta, curvature, cruise, vehicle, gains)
    psi_pf = law_psi_f + pf.delta  # (6)

    tracks, movers = track_readings(state.tracks, x, y, psi, bearings, distances, dt, rover_from)
    # SMZ: closest impact (4.1), then the engagement test and side (4.2-4.4).
    if distances.size:
        k = int(np.argmin(distances))
        rover = rover_from is not None and k >= rover_from
        moving = not rover and bool(movers.reading_moving[k])
        # Only a reading within 2 r_S becomes C_OA (refines SPEC 4.1, issue 15): a
        # sector's reading sits at the sector's centre, off the obstacle by up to
        # 2 rho sin(h/2), and a far one, kept because later readings are not nearer
        # than it, put a phantom C_OA 0.25 m inside a corridor 2 r_S + 0.3 m wide.
        # Beyond 2 r_S a C_OA cannot engage anyway, (12).
        if rover or distances[k] < 2.0 * r_s * (R_S_GROWTH_MAX if moving else 1.0):
            b_k, d_k = float(bearings[k]), float(distances[k])
            smz = update_impact(smz, x, y, psi, b_k, d_k, rover, moving)
    elif smz.c_rover:
        smz = SmzState()  # the rover it was is out of range or stale: nothing is there
    smz = confirm_impact(
        smz, x, y, psi, bearings, distances, dt, r_s, gains.impact_expiry_s, rover_from
    )
    r_s_oa, side_hint = smz_terms(smz, movers, (x, y, psi), law_psi_f, cruise, r_s)
    smz, dist, phi = engagement(
        smz, x, y, psi_pf, law_psi_f, r_s_oa, gains.hysteresis_rad, side_hint
    )

    if smz.engaged:
        tgt = avoidance_target(smz, x, y, psi, dist, phi, r_s_oa)
        oa = saturated_law(0.0, tgt.y1, tgt.theta, tgt.curvature, cruise, vehicle, gains)
        u, r = oa.u, oa.r
        target, tx, ty = TARGET_AVOID, tgt.x, tgt.y
    else:
        u, r = pf.u, pf.r
        target, tx, ty = TARGET_PATH, p.x, p.y
    # The certificate (core.safety): the admissible command nearest to the request.
    if sectors is None:
        n = distances.shape[0]
        sectors = shadows(np.full(n, x), np.full(n, y), bearings + psi, np.zeros(n), distances)
    safety, filt = filter_command(
        u,
        r,
        (x, y, psi),
        velocity if velocity is not None else (state.safety.u, state.safety.r),
        state.safety,
        sectors,
        gains.safety_margin_m,
        gains.lag_s if dead_time_s is None else dead_time_s,
        dt,
        params.response,
        # Other yaw rates, when the requested one is blocked: up to the law's turn in
        # place, k3 tanh(1), within the wheel limit |u| + L |r| <= R w_max, (7).
        (
            gains.k3 * math.tanh(1.0),
            vehicle.wheel_radius_m * vehicle.wheel_speed_max_rad_s,
            vehicle.half_track_m,
        ),
        movers,
    )
    u, r = filt.u, filt.r

    # The path's virtual target keeps moving meanwhile (paper Fig. 8c), eq (11).
    s_next = state.s + (u * math.cos(theta) + pf.k4 * s1) * dt
    if not path.closed:
        s_next = min(max(s_next, 0.0), path.length)
    w_left, w_right = wheel_speeds(u, r, vehicle)
    command = Command(
        u=u,
        r=r,
        w_left=w_left,
        w_right=w_right,
        target=target,
        target_x=tx,
        target_y=ty,
        s=state.s,
        s1=s1,
        y1=y1,
        theta=theta,
        delta=pf.delta,
        psi_pf=psi_pf,
        c_oa=(smz.c_x, smz.c_y) if smz.has_impact else None,
        side=smz.side,
        r_s=r_s_oa,
        sigma_oa=smz.engaged,
        smz_distance=dist,
        reached=False,
        filtered=filt.changed,
        certified=filt.certified,
        predicted_clearance=filt.clearance_m,
    )
    if reached:
        # Stopped at the end: zero, and the state stays as it was (the target too).
        return GuidanceState(state.s, state.smz, True, SafetyState()), replace(
            command,
            u=0.0,
            r=0.0,
            w_left=0.0,
            w_right=0.0,
            target=TARGET_NONE,
            target_x=p.x,
            target_y=p.y,
            c_oa=(state.smz.c_x, state.smz.c_y) if state.smz.has_impact else None,
            side=0,
            sigma_oa=False,
            smz_distance=math.inf,
            reached=True,
            filtered=False,
        )
    return GuidanceState(s_next, smz, False, safety, tracks), command
