"""Paths: waypoints with circular fillets, parametrised by arc length (SPEC section 2).

The planar frame is x east, y north; ``psi_F`` is counter-clockwise from east and
unbounded (continuous along the path and across laps of a closed path).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

from smz_rover.core.angles import wrap

_MIN_TURN = 1e-9
_LINE = 0
_ARC = 1


@dataclass(frozen=True, slots=True)
class PathPoint:
    """The Serret-Frenet frame at abscissa s: position, tangent angle (unbounded), curvature."""

    x: float
    y: float
    psi_f: float
    curvature: float


@dataclass(frozen=True, slots=True)
class _Segment:
    kind: int
    s0: float
    length: float
    x0: float
    y0: float
    psi0: float  # unbounded tangent angle at the segment start
    curvature: float  # 0 for lines, +-1/radius for arcs (positive = turning left)


class Path:
    """A piecewise line/arc curve built from ``[north, east]`` waypoints.

    Interior corners are rounded with circular fillets of ``fillet_radius_m``, shrunk
    where the adjacent legs are too short, so that the curvature exists everywhere.
    Open paths extend along their end tangents beyond [0, length] (curvature 0), so the
    Frenet frame is defined for any s; closed paths loop, and psi_F keeps winding.
    """

    def __init__(
        self,
        waypoints_ne: Sequence[Sequence[float]],
        fillet_radius_m: float = 1.0,
        closed: bool = False,
    ) -> None:
        pts = [(float(p[1]), float(p[0])) for p in waypoints_ne]  # (x east, y north)
        # Drop repeated points: a zero-length leg has no direction.
        dedup: list[tuple[float, float]] = []
        for p in pts:
            if not dedup or math.hypot(p[0] - dedup[-1][0], p[1] - dedup[-1][1]) > 1e-9:
                dedup.append(p)
        if closed and len(dedup) > 1 and math.dist(dedup[0], dedup[-1]) <= 1e-9:
            dedup.pop()
        if len(dedup) < 2:
            raise ValueError("path.waypoints: need at least two distinct waypoints")
        if closed and len(dedup) < 3:
            raise ValueError(
                "path.waypoints: a closed path needs at least three distinct waypoints"
            )
        if not fillet_radius_m > 0.0 or not math.isfinite(fillet_radius_m):
            # A sharp corner has no curvature: the law needs c(s) everywhere (SPEC 2).
            raise ValueError(f"path.fillet_radius_m = {fillet_radius_m}: must be > 0")
        self.closed = closed
        self.waypoints_xy: tuple[tuple[float, float], ...] = tuple(dedup)
        self._segments = _build_segments(dedup, fillet_radius_m, closed)
        self._starts = [seg.s0 for seg in self._segments]
        last = self._segments[-1]
        self.length = last.s0 + last.length
        # Total turning over one lap: psi_F(s + length) = psi_F(s) + lap_turn on closed paths.
        end_psi = last.psi0 + last.curvature * last.length
        self.lap_turn = end_psi - self._segments[0].psi0

    # -- evaluation -----------------------------------------------------------------

    def point(self, s: float) -> PathPoint:
        """Position, unbounded tangent angle and curvature at abscissa s."""
        laps_turn = 0.0
        if self.closed:
            laps = math.floor(s / self.length)
            s -= laps * self.length
            laps_turn = laps * self.lap_turn
        segs = self._segments
        if s <= 0.0:
            seg = segs[0]
            return _line_point(seg.x0, seg.y0, seg.psi0 + laps_turn, s)
        if s >= self.length:
            seg = segs[-1]
            end = _segment_point(seg, seg.length)
            return _line_point(end.x, end.y, end.psi_f + laps_turn, s - self.length)
        i = bisect.bisect_right(self._starts, s) - 1
        seg = segs[i]
        p = _segment_point(seg, s - seg.s0)
        if laps_turn:
            return PathPoint(p.x, p.y, p.psi_f + laps_turn, p.curvature)
        return p

    def closest_s(self, x: float, y: float) -> float:
        """Abscissa of the point of the path nearest to (x, y), for initialisation."""
        best_s, best_d = 0.0, math.inf
        for seg in self._segments:
            t = _project(seg, x, y)
            p = _segment_point(seg, t)
            d = math.hypot(x - p.x, y - p.y)
            if d < best_d:
                best_d, best_s = d, seg.s0 + t
        return best_s

    def polyline_ne(self, step_m: float = 0.25) -> list[tuple[float, float]]:
        """Sampled ``[north, east]`` points of the path (for plots and telemetry)."""
        n = max(2, math.ceil(self.length / step_m) + 1)
        out = []
        for i in range(n):
            p = self.point(self.length * i / (n - 1))
            out.append((p.y, p.x))
        return out

    @property
    def max_curvature(self) -> float:
        return max(abs(seg.curvature) for seg in self._segments)


def _line_point(x0: float, y0: float, psi: float, t: float) -> PathPoint:
    return PathPoint(x0 + t * math.cos(psi), y0 + t * math.sin(psi), psi, 0.0)


def _segment_point(seg: _Segment, t: float) -> PathPoint:
    if seg.kind == _LINE:
        return _line_point(seg.x0, seg.y0, seg.psi0, t)
    c = seg.curvature
    psi = seg.psi0 + c * t
    # Arc: integrate the tangent exactly. Centre is at radius 1/c to the left of the start.
    x = seg.x0 + (math.sin(psi) - math.sin(seg.psi0)) / c
    y = seg.y0 - (math.cos(psi) - math.cos(seg.psi0)) / c
    return PathPoint(x, y, psi, c)


def _project(seg: _Segment, x: float, y: float) -> float:
    """Arc-length parameter in [0, seg.length] of the closest point of a segment."""
    if seg.kind == _LINE:
        t = (x - seg.x0) * math.cos(seg.psi0) + (y - seg.y0) * math.sin(seg.psi0)
        return min(max(t, 0.0), seg.length)
    c = seg.curvature
    cx = seg.x0 - math.sin(seg.psi0) / c
    cy = seg.y0 + math.cos(seg.psi0) / c
    # Angle of the query point around the centre, measured like the start point's.
    start_ang = math.atan2(seg.y0 - cy, seg.x0 - cx)
    ang = math.atan2(y - cy, x - cx)
    sweep = seg.length * abs(c)
    d = wrap(ang - start_ang) if c > 0 else wrap(start_ang - ang)
    if d < 0.0:
        d += 2.0 * math.pi
    if d > sweep:  # outside the arc: nearest end
        return seg.length if (d - sweep) < (2.0 * math.pi - d) else 0.0
    return d / abs(c)


def _build_segments(
    pts: list[tuple[float, float]], fillet_radius: float, closed: bool
) -> list[_Segment]:
    n = len(pts)
    legs = n if closed else n - 1
    leg_dir = []
    leg_len = []
    for i in range(legs):
        p0, p1 = pts[i], pts[(i + 1) % n]
        leg_dir.append(math.atan2(p1[1] - p0[1], p1[0] - p0[0]))
        leg_len.append(math.hypot(p1[0] - p0[0], p1[1] - p0[1]))
    # Corner i sits at waypoint i, between leg i-1 and leg i.
    corners = range(n) if closed else range(1, n - 1)
    turn: dict[int, float] = {}
    tangent: dict[int, float] = {}
    for i in corners:
        d = wrap(leg_dir[i % legs] - leg_dir[(i - 1) % legs])
        if abs(d) > math.pi - 1e-6:
            raise ValueError(
                f"path.waypoints[{i}]: the path reverses direction there (no fillet fits)"
            )
        turn[i] = d
        tangent[i] = fillet_radius * math.tan(abs(d) / 2.0)
    # Shrink fillets whose tangent lengths do not fit on the adjacent legs.
    for leg in range(legs):
        a, b = leg, (leg + 1) % n
        need = tangent.get(a, 0.0) + tangent.get(b, 0.0)
        if need > leg_len[leg] and need > 0.0:
            k = leg_len[leg] / need
            for c in (a, b):
                if c in tangent:
                    tangent[c] *= k

    segments: list[_Segment] = []
    s = 0.0
    psi_unbounded = leg_dir[0]

    def add(kind: int, length: float, x0: float, y0: float, psi0: float, c: float) -> None:
        nonlocal s
        if length > 1e-12:
            segments.append(_Segment(kind, s, length, x0, y0, psi0, c))
            s += length

    for leg in range(legs):
        a, b = leg, (leg + 1) % n
        ax, ay = pts[a]
        t_start = tangent.get(a, 0.0) if (closed or a > 0) else 0.0
        t_end = tangent.get(b, 0.0) if (closed or b < n - 1) else 0.0
        cos_d, sin_d = math.cos(leg_dir[leg]), math.sin(leg_dir[leg])
        x0, y0 = ax + t_start * cos_d, ay + t_start * sin_d
        add(_LINE, leg_len[leg] - t_start - t_end, x0, y0, psi_unbounded, 0.0)
        if b in turn and (closed or b < n - 1):
            d = turn[b]
            if abs(d) > _MIN_TURN and tangent[b] > 0.0:
                radius = tangent[b] / math.tan(abs(d) / 2.0)
                bx, by = pts[b]
                xs, ys = bx - tangent[b] * cos_d, by - tangent[b] * sin_d
                add(_ARC, abs(d) * radius, xs, ys, psi_unbounded, math.copysign(1.0 / radius, d))
            psi_unbounded += d
    return segments
