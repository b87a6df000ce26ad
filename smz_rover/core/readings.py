"""Range readings as world points: stored at arrival, re-expressed at each tick.

A scan taken at 10 Hz would otherwise drift with the rover for up to 100 ms; keeping
the impacts in the world frame and turning them back into (bearing, distance)
against the current pose removes that error.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from smz_rover.core.records import Pose

FloatArray = npt.NDArray[np.float64]


def to_world(pose: Pose, bearings: FloatArray, distances: FloatArray) -> FloatArray:
    """(bearing relative to the heading, distance) pairs -> (N, 2) planar points."""
    ang = bearings + pose.psi
    return np.stack([pose.x + distances * np.cos(ang), pose.y + distances * np.sin(ang)], axis=1)


def relative(points: FloatArray, pose: Pose) -> tuple[FloatArray, FloatArray]:
    """(N, 2) planar points -> (bearings relative to the heading, distances)."""
    rel_x = points[:, 0] - pose.x
    rel_y = points[:, 1] - pose.y
    return np.arctan2(rel_y, rel_x) - pose.psi, np.hypot(rel_x, rel_y)
