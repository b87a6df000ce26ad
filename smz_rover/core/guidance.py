"""One guidance step: state + pose + range readings + dt in, command out.

Pure: no I/O, no clocks. Poses and readings are in the planar frame of SPEC
section 1 (x east, y north, psi counter-clockwise from east; reading bearings
relative to the heading, positive to the left). The service converts at its boundary.

The step is a pipeline of pure stages, after Nav2's controller server (one
``computeVelocityCommands(pose, velocity)``, the goal checker apart, a collision
monitor downstream): path errors and the goal check (core.goal), the speed limit
(core.speed), the law (core.law), the tracker (core.tracking), the SMZ target
(core.smz, with the moving objects' terms of core.moving), the autopilot's turn-rate
cap (core.autopilot) and, last, the safety filter (core.safety, keeping out of the
moving objects' swept regions too), which so certifies what the autopilot will execute.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from smz_rover.core.autopilot import cap_turn_rate
from smz_rover.core.fleet import follow_gap
from smz_rover.core.goal import PathErrors, goal_check, path_errors
from smz_rover.core.law import LawOutput, saturated_law, wheel_speeds
from smz_rover.core.moving import R_S_GROWTH_MAX, follow_speed, smz_terms
from smz_rover.core.params import GuidanceParams
from smz_rover.core.path import Path
from smz_rover.core.records import Pose as Pose
from smz_rover.core.safety import Filtered, SafetyState, Shadows, filter_command, shadows
from smz_rover.core.smz import (
    AvoidanceTarget,
    SmzState,
    avoidance_target,
    confirm_impact,
    engagement,
    kept_side,
    update_impact,
)
from smz_rover.core.speed import brake_speed, speed_limit
from smz_rover.core.tracking import Movers, Tracks, track_readings

FloatArray = npt.NDArray[np.float64]

TARGET_PATH = "path"
TARGET_AVOID = "avoid"
TARGET_NONE = "none"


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
    turn_capped: bool = False  # the request was slowed to the autopilot's turn-rate cap


def initial_state(path: Path, pose: Pose) -> GuidanceState:
    """Start the virtual target at the path point closest to the robot."""
    return GuidanceState(s=path.closest_s(pose.x, pose.y))


def smz_target(
    params: GuidanceParams,
    smz: SmzState,
    pose: Pose,
    bearings: FloatArray,
    distances: FloatArray,
    dt: float,
    rover_from: int | None,
    psi_pf: float,
    psi_f: float,
    movers: Movers,
    cruise: float,
) -> tuple[SmzState, float, float, AvoidanceTarget | None]:
    """The SMZ stage: closest impact (4.1), then the engagement test and side (4.2-4.4),
    with r_S and the side of a C_OA on a moving object from core.moving. Returns the SMZ
    state, |P - C_OA|, the radius used and the avoidance target when engaged."""
    x, y, psi = pose.x, pose.y, pose.psi
    r_s = params.r_s_m
    if distances.size:
        near = kept_side(smz, x, y, psi, bearings, distances, rover_from)
        k = int(np.argmin(near))
        rover = rover_from is not None and k >= rover_from
        moving = not rover and bool(movers.reading_moving[k])
        # Only a reading within 2 r_S becomes C_OA (refines SPEC 4.1, issue 15): a
        # sector's reading sits at the sector's centre, off the obstacle by up to
        # 2 rho sin(h/2), and a far one, kept because later readings are not nearer
        # than it, put a phantom C_OA 0.25 m inside a corridor 2 r_S + 0.3 m wide.
        # Beyond 2 r_S a C_OA cannot engage anyway, (12).
        if rover or near[k] < 2.0 * r_s * (R_S_GROWTH_MAX if moving else 1.0):
            b_k, d_k = float(bearings[k]), float(distances[k])
            smz = update_impact(smz, x, y, psi, b_k, d_k, rover, moving)
    elif smz.c_rover:
        smz = SmzState()  # the rover it was is out of range or stale: nothing is there
    gains = params.gains
    smz = confirm_impact(
        smz, x, y, psi, bearings, distances, dt, r_s, gains.impact_expiry_s, rover_from
    )
    r_s_oa, side_hint = smz_terms(smz, movers, (x, y, psi), psi_f, cruise, r_s)
    smz, dist, phi = engagement(smz, x, y, psi_pf, psi_f, r_s_oa, gains.hysteresis_rad, side_hint)
    if not smz.engaged:
        return smz, dist, r_s_oa, None
    return smz, dist, r_s_oa, avoidance_target(smz, x, y, psi, dist, phi, r_s_oa)


def certify(
    params: GuidanceParams,
    u: float,
    r: float,
    pose: Pose,
    velocity: tuple[float, float],
    last: SafetyState,
    sectors: Shadows,
    dead_time_s: float,
    dt: float,
    movers: Movers | None = None,
) -> tuple[SafetyState, Filtered, bool]:
    """The last stages: the autopilot's turn-rate cap, then the safety filter, so that
    the filter certifies the command the autopilot executes (``movers``: the tracked
    moving objects, whose swept regions it keeps out of). Returns the filter's state
    and verdict, and whether the cap slowed the request."""
    vehicle, cap = params.vehicle, params.turn_rate_cap_rad_s
    u, r, capped = cap_turn_rate(u, r, cap)
    safety, filt = filter_command(
        u,
        r,
        (pose.x, pose.y, pose.psi),
        velocity,
        last,
        sectors,
        params.limits.safety_margin_m,
        dead_time_s,
        dt,
        params.response,
        # Other yaw rates, when the requested one is blocked: up to the law's turn in
        # place, k3 tanh(1), and the cap, within the wheel limit |u| + L |r| <= R w_max, (7).
        (
            min(params.gains.k3 * math.tanh(1.0), cap),
            vehicle.wheel_radius_m * vehicle.wheel_speed_max_rad_s,
            vehicle.half_track_m,
        ),
        movers,
    )
    return safety, filt, capped


def _law(errors: PathErrors, cruise: float, params: GuidanceParams) -> LawOutput:
    return saturated_law(
        errors.s1,
        errors.y1,
        errors.theta,
        errors.curvature,
        cruise,
        params.vehicle,
        params.gains,
    )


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
    cruise_m_s: float | None = None,
    follow_m_s: float = math.inf,
    sectors: Shadows | None = None,
    velocity: tuple[float, float] | None = None,
    dead_time_s: float | None = None,
) -> tuple[GuidanceState, Command]:
    """Advance the guidance by dt seconds. ``bearings``/``distances`` are the readings;
    those from index ``rover_from`` on are points of other rovers (core.fleet).

    ``cruise_m_s``: the speed wanted; without it, the design speed u_d of
    ``params.limits``. ``follow_m_s``: a cap behind another rover (core.fleet); one
    behind a slower tracked object ahead is added here (core.moving.follow_speed).
    ``sectors``: the readings' shadows for the safety filter (each sector at its own
    scan's origin and width); without them the filter takes the readings as rays from
    the current pose. ``velocity``: the rover's (u, r); without it, the last command.
    ``dead_time_s``: from the pose's instant to the command acting (pose age + link
    delay); without it, T_lag."""
    limits, r_s = params.limits, params.r_s_m
    p = path.point(state.s)
    errors = path_errors(p, pose)
    goal = goal_check(path, state.s, pose, errors, state.reached, r_s, limits.goal_tolerance_m)
    x, y, psi = pose.x, pose.y, pose.psi
    widths = None
    if sectors is not None and sectors.size == distances.shape[0]:
        widths = np.arctan2(  # each sector's angle, lo edge to hi edge
            sectors.lo_c * sectors.hi_s - sectors.lo_s * sectors.hi_c,
            sectors.lo_c * sectors.hi_c + sectors.lo_s * sectors.hi_s,
        )
    tracks, movers = track_readings(
        state.tracks, x, y, psi, bearings, distances, dt, rover_from, widths=widths
    )
    # Behind a slower object going our way: follow it, beyond the SMZ's reach.
    wanted = limits.cruise_speed_m_s if cruise_m_s is None else cruise_m_s
    gap = follow_gap(r_s, limits.safety_margin_m)
    cruise = speed_limit(
        wanted,
        brake_speed(goal.to_go_m, limits.brake_decel_m_s2),
        min(follow_m_s, follow_speed(movers, x, y, psi, gap, wanted)),
    )
    law = goal.law
    pf = _law(law, cruise, params)
    psi_pf = law.psi_f + pf.delta  # (6)

    smz, dist, r_s_oa, tgt = smz_target(
        params,
        state.smz,
        pose,
        bearings,
        distances,
        dt,
        rover_from,
        psi_pf,
        law.psi_f,
        movers,
        cruise,
    )
    if tgt is not None:
        oa = saturated_law(
            0.0, tgt.y1, tgt.theta, tgt.curvature, cruise, params.vehicle, params.gains
        )
        u, r = oa.u, oa.r
        target, tx, ty = TARGET_AVOID, tgt.x, tgt.y
    else:
        u, r = pf.u, pf.r
        target, tx, ty = TARGET_PATH, p.x, p.y

    if sectors is None:
        n = distances.shape[0]
        sectors = shadows(
            np.full(n, pose.x), np.full(n, pose.y), bearings + pose.psi, np.zeros(n), distances
        )
    safety, filt, capped = certify(
        params,
        u,
        r,
        pose,
        velocity if velocity is not None else (state.safety.u, state.safety.r),
        state.safety,
        sectors,
        limits.lag_s if dead_time_s is None else dead_time_s,
        dt,
        movers,
    )
    u, r = filt.u, filt.r

    # The path's virtual target keeps moving meanwhile (paper Fig. 8c), eq (11).
    s1, theta = errors.s1, errors.theta
    s_next = state.s + (u * math.cos(theta) + pf.k4 * s1) * dt
    if not path.closed:
        s_next = min(max(s_next, 0.0), path.length)
    w_left, w_right = wheel_speeds(u, r, params.vehicle)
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
        y1=errors.y1,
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
        turn_capped=capped,
    )
    if goal.reached:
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
            turn_capped=False,
        )
    return GuidanceState(s_next, smz, False, safety, tracks), command
