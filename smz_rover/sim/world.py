"""World geometry of a scenario: circles, polygons and walls, moving or timed, at a
time; the distances and rays come from the one kernel, ``smz_rover.world.geometry``.

Coordinates are the scenario's ``[north, east]`` metres; ray bearings are absolute,
clockwise from north (NED), as a sensor on the vehicle would see them. Everything is
vectorised over obstacles and rays with numpy: one 72-ray scan of a 300-cylinder
BARN world is a few hundred microseconds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from smz_rover.world import geometry
from smz_rover.world.model import Obstacle

FloatArray = geometry.FloatArray


class World:
    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        seg_a, seg_b, seg_v, seg_t = [], [], [], []
        circ_c, circ_r, circ_v, circ_t = [], [], [], []
        self._polygons: list[tuple[FloatArray, FloatArray, tuple[float, float]]] = []
        for ob in obstacles:
            vel = (float(ob.velocity[0]), float(ob.velocity[1]))
            timing = (float(ob.appear_s), float(ob.vanish_s))
            if ob.circle is not None:
                circ_c.append(ob.circle.center)
                circ_r.append(ob.circle.radius)
                circ_v.append(vel)
                circ_t.append(timing)
                continue
            pts = [tuple(p) for p in (ob.polygon if ob.polygon is not None else ob.wall or [])]
            closed = ob.polygon is not None
            n = len(pts)
            for i in range(n if closed else n - 1):
                seg_a.append(pts[i])
                seg_b.append(pts[(i + 1) % n])
                seg_v.append(vel)
                seg_t.append(timing)
            if closed:
                self._polygons.append((np.array(pts, dtype=float), np.array(vel), timing))
        self._seg_a = np.array(seg_a, dtype=float).reshape(-1, 2)
        self._seg_b = np.array(seg_b, dtype=float).reshape(-1, 2)
        self._seg_v = np.array(seg_v, dtype=float).reshape(-1, 2)
        self._seg_t = np.array(seg_t, dtype=float).reshape(-1, 2)
        self._circ_c = np.array(circ_c, dtype=float).reshape(-1, 2)
        self._circ_r = np.array(circ_r, dtype=float).reshape(-1)
        self._circ_v = np.array(circ_v, dtype=float).reshape(-1, 2)
        self._circ_t = np.array(circ_t, dtype=float).reshape(-1, 2)
        self._static = not (self._seg_v.any() or self._circ_v.any()) and not (
            (self._seg_t[:, 0] > 0).any()
            or np.isfinite(self._seg_t[:, 1]).any()
            or (self._circ_t[:, 0] > 0).any()
            or np.isfinite(self._circ_t[:, 1]).any()
        )
        self._cache_t: float | None = None
        self._packed_t: float | None = None
        self._packed: geometry.Packed | None = None
        self._cache: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None = None

    @property
    def empty(self) -> bool:
        return self._seg_a.shape[0] == 0 and self._circ_c.shape[0] == 0

    def geometry_at(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Active (segment starts, segment ends, circle centres, circle radii) at time t."""
        if self._static and self._cache is not None:
            return self._cache
        if self._cache is not None and self._cache_t == t:
            return self._cache
        seg_on = (self._seg_t[:, 0] <= t) & (t < self._seg_t[:, 1])
        circ_on = (self._circ_t[:, 0] <= t) & (t < self._circ_t[:, 1])
        a = self._seg_a[seg_on] + self._seg_v[seg_on] * t
        b = self._seg_b[seg_on] + self._seg_v[seg_on] * t
        c = self._circ_c[circ_on] + self._circ_v[circ_on] * t
        r = self._circ_r[circ_on]
        self._cache_t, self._cache = t, (a, b, c, r)
        return self._cache

    def clearance(self, north: float, east: float, t: float = 0.0) -> float:
        """Distance from a point to the nearest obstacle geometry (0 inside a polygon)."""
        if not (self._static and self._packed is not None) and self._packed_t != t:
            polygons = [pts + vel * t for pts, vel, (t0, t1) in self._polygons if t0 <= t < t1]
            self._packed = geometry.pack(*self.geometry_at(t), polygons)
            self._packed_t = t
        assert self._packed is not None
        return geometry.packed_clearance(north, east, self._packed)

    def raycast(
        self,
        north: float,
        east: float,
        bearings_rad: FloatArray,
        max_range: float,
        t: float = 0.0,
    ) -> FloatArray:
        """Distance along each absolute bearing (clockwise from north) to the first hit.

        Rays that hit nothing within ``max_range`` return ``inf``; a ray starting inside
        a circle returns 0.
        """
        return geometry.raycast(north, east, bearings_rad, max_range, *self.geometry_at(t))

    def sector_min(
        self,
        north: float,
        east: float,
        centres_rad: FloatArray,
        half_width_rad: float,
        max_range: float,
        t: float = 0.0,
    ) -> FloatArray:
        """Nearest obstacle point within each sector (``geometry.sector_min``)."""
        return geometry.sector_min(
            north, east, centres_rad, half_width_rad, max_range, *self.geometry_at(t)
        )
