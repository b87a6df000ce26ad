"""Paths: fillets give a curvature everywhere; psi_F is continuous and unbounded."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.core.angles import wrap
from smz_rover.core.path import Path

SQUARE = [[0, 0], [0, 10], [10, 10], [10, 0]]


def test_straight_line_frame() -> None:
    path = Path([[0, 0], [0, 10]])  # due east
    p = path.point(4.0)
    assert (p.x, p.y, p.psi_f, p.curvature) == pytest.approx((4.0, 0.0, 0.0, 0.0))
    assert path.length == pytest.approx(10.0)
    # Beyond the ends the frame continues along the end tangents.
    assert path.point(12.0).x == pytest.approx(12.0)
    assert path.point(-1.0).x == pytest.approx(-1.0)


def test_fillet_rounds_the_corner() -> None:
    path = Path([[0, 0], [0, 10], [10, 10]], fillet_radius_m=2.0)  # east, then north: left turn
    assert path.length == pytest.approx(8 + 8 + math.pi)  # two legs shortened by 2, quarter arc
    mid = path.point(8 + math.pi / 2)
    assert mid.curvature == pytest.approx(0.5)
    assert mid.psi_f == pytest.approx(math.pi / 4)
    end = path.point(path.length)
    assert (end.x, end.y, end.psi_f) == pytest.approx((10.0, 10.0, math.pi / 2))


def test_closed_path_winds_unbounded() -> None:
    path = Path(SQUARE, fillet_radius_m=1.0, closed=True)  # counter-clockwise square
    assert path.lap_turn == pytest.approx(2 * math.pi)
    a, b = path.point(1.0), path.point(1.0 + path.length)
    assert (b.x, b.y) == pytest.approx((a.x, a.y))
    assert b.psi_f == pytest.approx(a.psi_f + 2 * math.pi)


def _refused_for_a_reason(pts: list[tuple[float, float]], closed: bool, why: str) -> None:
    """A refusal names a defect the waypoints really have: too few distinct points for
    the kind of path, or a corner where the path turns back on itself (no fillet fits).

    Break and fail (observed): ``_build_segments`` refusing any turn over 90 deg as a
    reversal -> "waypoints[1] turns 2.4 rad, not back" (the old test just returned)."""
    kept: list[tuple[float, float]] = []
    for q in pts:  # points closer than 1e-9 are one waypoint (Path's own tolerance)
        if all(math.dist(q, k) > 1e-9 for k in kept):
            kept.append(q)
    distinct = len(kept)
    if "two distinct" in why:
        assert distinct < 2, why
    elif "three distinct" in why:
        assert closed and distinct < 3, why
    else:
        found = re.fullmatch(r"path\.waypoints\[(\d+)\]: the path reverses direction there.*", why)
        assert found is not None, why
        if distinct < len(pts):
            return  # a waypoint merged: the index is of the merged list
        i, n = int(found.group(1)), len(pts)
        (ax, ay), (bx, by), (cx, cy) = pts[i - 1], pts[i], pts[(i + 1) % n]
        turn = math.atan2(
            (bx - ax) * (cy - by) - (by - ay) * (cx - bx),
            (bx - ax) * (cx - bx) + (by - ay) * (cy - by),
        )
        assert abs(turn) > math.pi - 1e-5, f"waypoints[{i}] turns {abs(turn):.1f} rad, not back"


@settings(max_examples=60, deadline=None)
@given(
    pts=st.lists(
        st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=2, max_size=8, unique=True
    ),
    radius=st.floats(0.01, 5.0),
    closed=st.booleans(),
)
def test_frame_is_continuous_and_curvature_is_dpsi_ds(
    pts: list[tuple[float, float]], radius: float, closed: bool
) -> None:
    try:
        path = Path(pts, fillet_radius_m=radius, closed=closed)
    except ValueError as exc:
        _refused_for_a_reason(pts, closed, str(exc))
        return
    n = 400
    h = path.length / n
    prev = path.point(0.0)
    for i in range(1, n + 1):
        cur = path.point(i * h)
        assert math.hypot(cur.x - prev.x, cur.y - prev.y) <= h * (1 + 1e-6) + 1e-9
        assert abs(cur.psi_f - prev.psi_f) <= path.max_curvature * h + 1e-6
        prev = cur
    # Curvature is the derivative of the tangent angle (central differences off joints).
    for i in range(1, n):
        s = (i + 0.5) * h
        e = 1e-5
        a, b, m = path.point(s - e), path.point(s + e), path.point(s)
        if a.curvature == b.curvature == m.curvature:
            assert (b.psi_f - a.psi_f) / (2 * e) == pytest.approx(m.curvature, abs=1e-4)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-20, 30), y=st.floats(-20, 30))
def test_closest_point_is_closest(x: float, y: float) -> None:
    path = Path(SQUARE, fillet_radius_m=2.0)
    s = path.closest_s(x, y)
    p = path.point(s)
    best = math.hypot(x - p.x, y - p.y)
    for i in range(501):
        q = path.point(path.length * i / 500)
        assert best <= math.hypot(x - q.x, y - q.y) + 1e-6
    # The closest point of an interior point sees the robot along the normal.
    if 0 < s < path.length and best > 1e-6:
        assert abs(wrap(math.atan2(y - p.y, x - p.x) - p.psi_f)) == pytest.approx(
            math.pi / 2, abs=1e-4
        )


def test_bad_waypoints_are_refused() -> None:
    with pytest.raises(ValueError, match="two distinct"):
        Path([[1, 1], [1, 1]])
    with pytest.raises(ValueError, match="reverses"):
        Path([[0, 0], [0, 10], [0, 0]], fillet_radius_m=1.0)
