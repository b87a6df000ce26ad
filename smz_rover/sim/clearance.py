"""A faster ``World.clearance`` for the simulator's per-step checks in static worlds.

``World.clearance`` is general (moving and timed obstacles, inside-polygon test) and
costs tens of microseconds in numpy call overhead; the simulator asks it 50 to 200
times per simulated second. In a static world the geometry never changes, so the
distances to segments and circles are computed here from pre-packed coordinates:
plain Python for small worlds, numpy for large ones.

The one thing left out is the inside-polygon test. It cannot matter while the
vehicle has not collided: to get inside a polygon the reference point must cross an
edge, and the collision check (clearance < footprint, checked at every 5 ms step)
stops it first. So the simulator uses this only before a collision, with a positive
footprint, and ``World.clearance`` otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from smz_rover.world.model import Obstacle
from smz_rover.sim.world import World

_PYTHON_MAX = 48  # primitives up to which a Python loop beats numpy's call overhead


def is_static(obstacles: list[Obstacle]) -> bool:
    return all(
        ob.velocity == (0.0, 0.0) and ob.appear_s == 0.0 and math.isinf(ob.vanish_s)
        for ob in obstacles
    )


class StaticClearance:
    """Distance from a point to the nearest segment or circle of a static world."""

    def __init__(self, world: World) -> None:
        a, b, c, r = world.geometry_at(0.0)
        ab = b - a
        den = np.einsum("ij,ij->i", ab, ab)
        den[den == 0.0] = 1.0
        self._a, self._ab, self._inv = a, ab, 1.0 / den
        self._c, self._r = c, r
        self._small = a.shape[0] + c.shape[0] <= _PYTHON_MAX
        self._segs = [
            (float(a[i, 0]), float(a[i, 1]), float(ab[i, 0]), float(ab[i, 1]), float(1.0 / den[i]))
            for i in range(a.shape[0])
        ]
        self._circles = [(float(c[i, 0]), float(c[i, 1]), float(r[i])) for i in range(c.shape[0])]

    def __call__(self, north: float, east: float) -> float:
        if self._small:
            return self._python(north, east)
        return self._numpy(north, east)

    def _python(self, x: float, y: float) -> float:
        best2 = math.inf
        for ax, ay, abx, aby, inv in self._segs:
            dx, dy = x - ax, y - ay
            u = (dx * abx + dy * aby) * inv
            u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
            ex, ey = dx - u * abx, dy - u * aby
            d2 = ex * ex + ey * ey
            if d2 < best2:
                best2 = d2
        best = math.sqrt(best2)
        for cx, cy, r in self._circles:
            d = math.hypot(x - cx, y - cy) - r
            if d < best:
                best = d
        return max(best, 0.0)

    def _numpy(self, x: float, y: float) -> float:
        best = math.inf
        if self._a.shape[0]:
            d = np.array([x, y]) - self._a
            u = np.clip((d * self._ab).sum(axis=1) * self._inv, 0.0, 1.0)
            e = d - self._ab * u[:, None]
            best = math.sqrt(float((e * e).sum(axis=1).min()))
        if self._c.shape[0]:
            best = min(
                best, float((np.hypot(self._c[:, 0] - x, self._c[:, 1] - y) - self._r).min())
            )
        return max(best, 0.0)
