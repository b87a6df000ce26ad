"""The goal checker: has the rover reached the end of an open path, and how far is left.

Separate from the law, as Nav2's goal checker is from its controller: it reads the
path errors and returns a verdict, the distance left for the brake (core.speed), and
the errors the law should track (the path's, or past the end its tangent reversed).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from smz_rover.core.angles import wrap
from smz_rover.core.path import Path, PathPoint
from smz_rover.core.records import Pose


class PathErrors(NamedTuple):
    """Frenet errors w.r.t. a reference point and the reference's heading and curvature."""

    s1: float
    y1: float
    theta: float
    psi_f: float
    curvature: float


class GoalStatus(NamedTuple):
    reached: bool
    to_go_m: float  # what the brake stops over; inf on a closed path (no end)
    law: PathErrors  # the errors the law tracks


def path_errors(point: PathPoint, pose: Pose) -> PathErrors:
    """Frenet errors of the pose w.r.t. the path target p(s) (SPEC 2)."""
    ct, st = math.cos(point.psi_f), math.sin(point.psi_f)
    ex, ey = pose.x - point.x, pose.y - point.y
    return PathErrors(
        ex * ct + ey * st,
        -ex * st + ey * ct,
        wrap(pose.psi - point.psi_f),
        point.psi_f,
        point.curvature,
    )


def goal_check(
    path: Path,
    s: float,
    pose: Pose,
    errors: PathErrors,
    reached: bool,
    r_s: float,
    tolerance_m: float,
) -> GoalStatus:
    """The end of an open path (SPEC 3); ``s`` is the virtual target's abscissa,
    ``errors`` the pose's w.r.t. it, ``reached`` the previous verdict (it latches)."""
    if path.closed:
        return GoalStatus(False, math.inf, errors)
    s1, y1 = errors.s1, errors.y1
    end = path.point(path.length)
    to_end = math.hypot(pose.x - end.x, pose.y - end.y)
    # Reached: at the last waypoint, or level with it and within r_S of it once the
    # virtual target is there (beside it, e.g. after avoiding something at the goal:
    # the brake would otherwise hold the rover still for ever, never "reached").
    # (Within r_S of the end itself: |y1| <= r_S alone took a rover 5 m past the goal,
    # on the far side of a wall, for "reached" in corridor-narrow.)
    level = s >= path.length and s1 >= -tolerance_m and to_end <= r_s
    reached = reached or level or to_end <= tolerance_m
    if s >= path.length and s1 > tolerance_m:
        # Past the end (an avoidance carried the rover beyond the goal): the target
        # cannot move back, and the law only ever drives along the path's direction,
        # so the rover would creep away. Follow the end's tangent reversed instead
        # (the same Frenet errors in a frame turned by pi, straight), back to the end.
        law = PathErrors(-s1, -y1, wrap(errors.theta - math.pi), errors.psi_f + math.pi, 0.0)
        return GoalStatus(reached, math.hypot(s1, y1), law)
    # Not only the projection on the path: beside the end (avoiding), s + s1 reaches
    # the length with the rover metres off the path, and a zero cruise froze it there
    # for ever; so the cross-track error counts too (refines SPEC 3, end of path).
    # Not the distance to the end: past the end that would drive on, away from it.
    return GoalStatus(reached, max(path.length - (s + s1), abs(y1)), errors)
