"""The one geometry kernel: distances, ray casts and sector minima against segments,
discs and polygons, vectorised with numpy.

Its users: the simulator's ``World`` (clearance, the collision check, the sensors'
rays and sectors), the scenario runners (the clearance of every physics step, through
the simulator), the soak generator (obstacles placed ``2 r_S + margin`` apart) and the
tests. Coordinates are ``[north, east]`` metres; bearings are absolute, clockwise from
north (NED). Segments are given as start points ``a`` (M, 2) and ends ``b`` (M, 2),
discs as centres ``c`` (K, 2) and radii ``r`` (K,).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from smz_rover.world.model import Obstacle

FloatArray = npt.NDArray[np.float64]


def _points(pts: Sequence[Sequence[float]] | FloatArray) -> FloatArray:
    return np.asarray(pts, dtype=float).reshape(-1, 2)


def point_segment_distances(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from each point ``p`` (P, 2) to each segment ``a b`` (M, 2): (P, M)."""
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    den = np.where(den == 0.0, 1.0, den)
    u = np.clip(np.einsum("pmi,mi->pm", p[:, None, :] - a[None, :, :], ab) / den, 0.0, 1.0)
    e = a[None, :, :] + ab[None, :, :] * u[:, :, None] - p[:, None, :]  # closest - p
    return np.asarray(np.hypot(e[..., 0], e[..., 1]))


def segment_distances(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray) -> FloatArray:
    """Distance between each segment ``a b`` (M, 2) and each segment ``c d`` (N, 2):
    (M, N), 0 where they cross (touching gives 0 through the endpoint distances)."""

    def orient(p: FloatArray, q: FloatArray, s: FloatArray) -> FloatArray:
        return np.asarray(
            (q[..., 0] - p[..., 0]) * (s[..., 1] - p[..., 1])
            - (q[..., 1] - p[..., 1]) * (s[..., 0] - p[..., 0])
        )

    A, B = a[:, None, :], b[:, None, :]
    C, D = c[None, :, :], d[None, :, :]
    cross = (orient(C, D, A) * orient(C, D, B) < 0.0) & (orient(A, B, C) * orient(A, B, D) < 0.0)
    ends = np.minimum.reduce(
        [
            point_segment_distances(a, c, d),
            point_segment_distances(b, c, d),
            point_segment_distances(c, a, b).T,
            point_segment_distances(d, a, b).T,
        ]
    )
    return np.where(cross, 0.0, ends)


def inside_polygon(poly: FloatArray, p: FloatArray) -> npt.NDArray[np.bool_]:
    """Even-odd test of each point ``p`` (P, 2) against the polygon ``poly`` (V, 2)."""
    x, y = poly[None, :, 0], poly[None, :, 1]
    xj, yj = np.roll(x, 1, axis=1), np.roll(y, 1, axis=1)
    pn, pe = p[:, 0:1], p[:, 1:2]
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = ((y > pe) != (yj > pe)) & (pn < (xj - x) * (pe - y) / (yj - y) + x)
    return np.asarray(np.count_nonzero(cross, axis=1) % 2 == 1)


@dataclass(frozen=True, eq=False)
class Packed:
    """Segments, discs and polygons packed for repeated point queries (``clearance``):
    what does not depend on the point is computed once."""

    a: FloatArray  # segment starts (M, 2)
    ab: FloatArray  # segment directions b - a (M, 2)
    inv: FloatArray  # 1 / |ab|^2 (1 for a zero-length segment) (M,)
    c: FloatArray  # disc centres (K, 2)
    r: FloatArray  # disc radii (K,)
    edges: FloatArray  # polygon edges as (x, y, x_prev, y_prev) rows (E, 4)
    edge_polygon: npt.NDArray[np.intp]  # the polygon of each edge (E,)
    polygons: int


def pack(
    a: FloatArray, b: FloatArray, c: FloatArray, r: FloatArray, polygons: Sequence[FloatArray] = ()
) -> Packed:
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    inv = 1.0 / np.where(den == 0.0, 1.0, den)
    rows = [np.hstack([poly, np.roll(poly, 1, axis=0)]) for poly in polygons]
    edges = np.concatenate(rows) if rows else np.zeros((0, 4))
    ids = np.repeat(np.arange(len(rows)), [len(poly) for poly in polygons]).astype(np.intp)
    return Packed(a, ab, inv, c, r, edges, ids, len(rows))


def packed_clearance(north: float, east: float, g: Packed) -> float:
    """Distance from a point to the nearest segment or disc, 0 inside a disc or polygon."""
    best = math.inf
    if g.a.shape[0]:
        ax, ay, abx, aby = g.a[:, 0], g.a[:, 1], g.ab[:, 0], g.ab[:, 1]
        u = np.minimum(np.maximum(((north - ax) * abx + (east - ay) * aby) * g.inv, 0.0), 1.0)
        ex, ey = ax + abx * u - north, ay + aby * u - east  # closest point - p
        best = math.sqrt(float((ex * ex + ey * ey).min()))
    if g.c.shape[0]:
        best = min(best, float((np.hypot(g.c[:, 0] - north, g.c[:, 1] - east) - g.r).min()))
    if g.polygons:
        x, y, xj, yj = g.edges.T
        with np.errstate(divide="ignore", invalid="ignore"):
            cross = ((y > east) != (yj > east)) & (north < (xj - x) * (east - y) / (yj - y) + x)
        if (np.bincount(g.edge_polygon[cross], minlength=g.polygons) % 2).any():
            return 0.0
    return max(best, 0.0)


def clearance(
    north: float,
    east: float,
    a: FloatArray,
    b: FloatArray,
    c: FloatArray,
    r: FloatArray,
    polygons: Sequence[FloatArray] = (),
) -> float:
    """Distance from a point to the nearest segment or disc, 0 inside a disc or polygon."""
    return packed_clearance(north, east, pack(a, b, c, r, polygons))


def raycast(
    north: float,
    east: float,
    bearings_rad: FloatArray,
    max_range: float,
    a: FloatArray,
    b: FloatArray,
    c: FloatArray,
    r: FloatArray,
) -> FloatArray:
    """Distance along each absolute bearing to the first hit; ``inf`` beyond
    ``max_range``; 0 for a ray starting inside a disc."""
    out = np.full(bearings_rad.shape[0], np.inf)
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
    north: float,
    east: float,
    centres_rad: FloatArray,
    half_width_rad: float,
    max_range: float,
    a: FloatArray,
    b: FloatArray,
    c: FloatArray,
    r: FloatArray,
) -> FloatArray:
    """Nearest obstacle point within each sector (absolute bearing +- ``half_width_rad``
    < pi/2): what a lidar bridge reports per sector.

    Exact, not sampled: the distance to a segment or a disc is convex along it, so its
    minimum over the part inside a wedge is at the closest point (when that is inside),
    at an endpoint inside, or where an edge ray crosses it. ``inf`` when nothing lies
    within ``max_range``.
    """
    if half_width_rad <= 0.0:
        return raycast(north, east, centres_rad, max_range, a, b, c, r)
    edges = raycast(
        north,
        east,
        np.concatenate([centres_rad - half_width_rad, centres_rad + half_width_rad]),
        np.inf,
        a,
        b,
        c,
        r,
    )
    n = centres_rad.shape[0]
    out = np.minimum(edges[:n], edges[n:])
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


# -- shapes: one obstacle's geometry, for distances between obstacles ---------------------


@dataclass(frozen=True, eq=False)
class Shape:
    """An obstacle's geometry as boundary elements (at rest, at time 0)."""

    a: FloatArray  # segment starts (M, 2)
    b: FloatArray  # segment ends (M, 2)
    c: FloatArray  # disc centres (K, 2)
    r: FloatArray  # disc radii (K,)
    area: FloatArray | None  # a polygon's vertices: points inside are in the obstacle
    anchors: FloatArray  # points of the obstacle, for containment of one in another


def shape_of(ob: Obstacle) -> Shape:
    none = np.zeros((0, 2))
    if ob.circle is not None:
        c = _points([ob.circle.center])
        return Shape(none, none, c, np.array([float(ob.circle.radius)]), None, c)
    closed = ob.polygon is not None
    pts = _points(ob.polygon if ob.polygon is not None else ob.wall or [])
    ends = np.roll(pts, -1, axis=0)
    m = len(pts) if closed else len(pts) - 1
    return Shape(pts[:m], ends[:m], none, np.zeros(0), pts if closed else None, pts)


def point_distance(p: tuple[float, float], s: Shape) -> float:
    """Distance from a point to a shape (0 inside it)."""
    polygons = () if s.area is None else (s.area,)
    return clearance(p[0], p[1], s.a, s.b, s.c, s.r, polygons)


def distance(s: Shape, t: Shape) -> float:
    """Distance between two shapes: 0 if they touch, cross or one contains the other."""
    if s.area is not None and inside_polygon(s.area, t.anchors).any():
        return 0.0
    if t.area is not None and inside_polygon(t.area, s.anchors).any():
        return 0.0
    parts = [math.inf]
    if s.a.shape[0] and t.a.shape[0]:
        parts.append(float(segment_distances(s.a, s.b, t.a, t.b).min()))
    if s.a.shape[0] and t.c.shape[0]:
        parts.append(float((point_segment_distances(t.c, s.a, s.b) - t.r[:, None]).min()))
    if s.c.shape[0] and t.a.shape[0]:
        parts.append(float((point_segment_distances(s.c, t.a, t.b) - s.r[:, None]).min()))
    if s.c.shape[0] and t.c.shape[0]:
        gap = s.c[:, None, :] - t.c[None, :, :]
        centres = np.hypot(gap[..., 0], gap[..., 1])
        parts.append(float((centres - s.r[:, None] - t.r[None, :]).min()))
    return max(min(parts), 0.0)


def self_gap(s: Shape) -> float:
    """The narrowest passage inside one wall: the distance between its non-adjacent
    segments (a U's two arms). Convex polygons, circles and single segments: inf."""
    n = s.a.shape[0]
    if s.area is not None or n < 3:
        return math.inf
    d = segment_distances(s.a, s.b, s.a, s.b)
    i, j = np.triu_indices(n, k=2)
    return float(d[i, j].min())
