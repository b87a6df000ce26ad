"""World geometry of a scenario: circles, polygons and walls, moving or timed.

Coordinates are the scenario's ``[north, east]`` metres; ray bearings are absolute,
clockwise from north (NED), as a sensor on the vehicle would see them. Everything is
vectorised over obstacles and rays with numpy: one 72-ray scan of a 300-cylinder
BARN world is a few hundred microseconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from smz_rover.world.model import Obstacle

FloatArray = npt.NDArray[np.float64]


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
        a, b, c, r = self.geometry_at(t)
        p = np.array([north, east])
        best = math.inf
        if a.shape[0]:
            ab = b - a
            denom = np.einsum("ij,ij->i", ab, ab)
            denom[denom == 0.0] = 1.0
            u = np.clip(np.einsum("ij,ij->i", p - a, ab) / denom, 0.0, 1.0)
            closest = a + ab * u[:, None]
            best = float(np.min(np.hypot(*(closest - p).T)))
        if c.shape[0]:
            best = min(best, float(np.min(np.hypot(*(c - p).T) - r)))
        for pts, vel, (t0, t1) in self._polygons:
            if t0 <= t < t1 and _inside(pts + vel * t, north, east):
                return 0.0
        return max(best, 0.0)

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
        n_rays = bearings_rad.shape[0]
        out = np.full(n_rays, np.inf)
        a, b, c, r = self.geometry_at(t)
        d = np.stack([np.cos(bearings_rad), np.sin(bearings_rad)], axis=1)  # (north, east)
        o = np.array([north, east])
        if a.shape[0]:
            e = b - a  # (M, 2)
            w = a - o  # (M, 2)
            # Solve o + t d = a + s e:  t = cross(w, e)/cross(d, e), s = cross(w, d)/cross(d, e)
            den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # (N, M)
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / den
                ss = (w[None, :, 0] * d[:, None, 1] - w[None, :, 1] * d[:, None, 0]) / den
            hit = (np.abs(den) > 1e-12) & (tt >= 0.0) & (ss >= 0.0) & (ss <= 1.0)
            tt = np.where(hit, tt, np.inf)
            out = np.minimum(out, tt.min(axis=1))
        if c.shape[0]:
            oc = c - o  # (K, 2)
            proj = d @ oc.T  # (N, K)
            dist2 = np.einsum("ij,ij->i", oc, oc)[None, :]
            disc = r[None, :] ** 2 - (dist2 - proj**2)
            with np.errstate(invalid="ignore"):
                root = np.sqrt(disc)
            t_hit = np.where(dist2 <= r[None, :] ** 2, 0.0, proj - root)
            ok = (disc >= 0.0) & (t_hit >= 0.0)
            out = np.minimum(out, np.where(ok, t_hit, np.inf).min(axis=1))
        out[out > max_range] = np.inf
        return out

    def sector_min(
        self,
        north: float,
        east: float,
        centres_rad: FloatArray,
        half_width_rad: float,
        max_range: float,
        t: float = 0.0,
    ) -> FloatArray:
        """Nearest obstacle point within each sector (absolute bearing, clockwise from
        north, +- ``half_width_rad`` < pi/2): what a lidar bridge reports per sector.

        Exact, not sampled: the distance to a segment or a disc is convex along it, so
        its minimum over the part inside a wedge is at the closest point (when that is
        inside), at an endpoint inside, or where an edge ray crosses it. ``inf`` when
        nothing lies within ``max_range``.
        """
        if half_width_rad <= 0.0:
            return self.raycast(north, east, centres_rad, max_range, t)
        edges = self.raycast(
            north,
            east,
            np.concatenate([centres_rad - half_width_rad, centres_rad + half_width_rad]),
            np.inf,
            t,
        )
        n = centres_rad.shape[0]
        out = np.minimum(edges[:n], edges[n:])
        a, b, c, r = self.geometry_at(t)
        o = np.array([north, east])
        cand: list[FloatArray] = []
        if a.shape[0]:
            ab = b - a
            den = np.einsum("ij,ij->i", ab, ab)
            den[den == 0.0] = 1.0
            k = np.clip(np.einsum("ij,ij->i", o - a, ab) / den, 0.0, 1.0)
            cand += [a - o, b - o, a + ab * k[:, None] - o]
        if c.shape[0]:
            oc = c - o
            dist = np.hypot(oc[:, 0], oc[:, 1])
            scale = np.where(dist > 0.0, np.maximum(dist - r, 0.0) / np.where(dist > 0, dist, 1), 0)
            cand.append(oc * scale[:, None])
        if cand:
            pts = np.concatenate(cand)  # (P, 2) candidate nearest points, relative to o
            rng = np.hypot(pts[:, 0], pts[:, 1])
            bearing = np.arctan2(pts[:, 1], pts[:, 0])
            off = (bearing[None, :] - centres_rad[:, None] + np.pi) % (2.0 * np.pi) - np.pi
            inside = (np.abs(off) <= half_width_rad) | (rng[None, :] == 0.0)
            out = np.minimum(out, np.where(inside, rng[None, :], np.inf).min(axis=1))
        out[out > max_range] = np.inf
        return out


def _inside(poly: FloatArray, north: float, east: float) -> bool:
    """Even-odd point-in-polygon test."""
    x, y = poly[:, 0], poly[:, 1]
    xj, yj = np.roll(x, 1), np.roll(y, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = ((y > east) != (yj > east)) & (north < (xj - x) * (east - y) / (yj - y) + x)
    return bool(np.count_nonzero(cross) % 2)
