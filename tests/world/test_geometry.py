"""The one geometry kernel (smz_rover.world.geometry) and its users agreeing on it.

The users: the simulator's ``World.clearance`` (its sensors' rays come from the same
module), the clearance the runners record (``Autopilot.clearance``, every physics step)
and the soak generator's obstacle distances (``shape_of``, ``point_distance``,
``distance``). They are checked on random circles, polygons and walls against an
independent scalar computation (plain Python distances, matplotlib's point-in-polygon).
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as MplPath

from smz_rover.sim.autopilot import Autopilot
from smz_rover.sim.world import World
from smz_rover.world import geometry
from smz_rover.world.model import Obstacle, parse_scenario

Pt = tuple[float, float]

coord = st.floats(-10.0, 10.0, allow_nan=False)
point = st.tuples(coord, coord)


@st.composite
def obstacles(draw: st.DrawFn) -> dict[str, Any]:
    kind = draw(st.sampled_from(("circle", "polygon", "wall")))
    if kind == "circle":
        return {"circle": {"center": list(draw(point)), "radius": draw(st.floats(0.05, 4.0))}}
    if kind == "wall":
        return {"wall": [list(p) for p in draw(st.lists(point, min_size=2, max_size=5))]}
    # A star-shaped polygon: vertices at increasing angles around a centre (simple).
    cn, ce = draw(point)
    n = draw(st.integers(3, 7))
    radii = draw(st.lists(st.floats(0.2, 4.0), min_size=n, max_size=n))
    start = draw(st.floats(0.0, 2.0 * math.pi))
    pts = [
        [
            cn + r * math.cos(start + 2.0 * math.pi * k / n),
            ce + r * math.sin(start + 2 * math.pi * k / n),
        ]
        for k, r in enumerate(radii)
    ]
    return {"polygon": pts}


def _point_seg(p: Pt, a: Pt, b: Pt) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    den = dx * dx + dy * dy
    t = 0.0 if den == 0.0 else ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / den
    t = min(max(t, 0.0), 1.0)
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def _oracle(p: Pt, ob: Obstacle) -> float:
    """Distance from a point to one obstacle, computed independently of the kernel."""
    if ob.circle is not None:
        return max(math.dist(p, ob.circle.center) - ob.circle.radius, 0.0)
    pts = [tuple(map(float, q)) for q in (ob.polygon or ob.wall or [])]
    closed = ob.polygon is not None
    ring = [*pts, pts[0]] if closed else pts
    d = min(_point_seg(p, ring[i], ring[i + 1]) for i in range(len(ring) - 1))
    if closed and MplPath(np.array(pts)).contains_point(p) and d > 1e-9:
        return 0.0
    return d


def _autopilot_clearance(items: list[dict[str, Any]], p: Pt) -> float:
    """The clearance a runner records: the simulator's, with its vehicle at ``p``."""
    sc = parse_scenario(
        {
            "name": "geometry",
            "path": {"waypoints": [[100.0, 100.0], [120.0, 100.0]]},
            "start": {"north": 100.0, "east": 100.0},
            "world": {"obstacles": items},
        }
    )
    ap = Autopilot(sc)
    ap.vehicle.north, ap.vehicle.east = p
    return ap.clearance()


@settings(max_examples=150, deadline=None)
@given(
    items=st.lists(obstacles(), min_size=1, max_size=5),
    probes=st.lists(point, min_size=1, max_size=6),
)
def test_the_users_agree_on_random_shapes(items: list[dict[str, Any]], probes: list[Pt]) -> None:
    obs = [Obstacle.model_validate(o) for o in items]
    world = World(obs)
    shapes = [geometry.shape_of(o) for o in obs]
    for p in probes:
        expected = min(_oracle(p, o) for o in obs)
        assert world.clearance(*p) == pytest.approx(expected, abs=1e-9)
        assert min(geometry.point_distance(p, s) for s in shapes) == pytest.approx(
            expected, abs=1e-9
        )
    assert _autopilot_clearance(items, probes[0]) == pytest.approx(
        world.clearance(*probes[0]), abs=1e-12
    )


def _boundary(ob: Obstacle, step: float) -> np.ndarray:
    if ob.circle is not None:
        (n, e), r = ob.circle.center, ob.circle.radius
        a = np.linspace(
            0.0, 2.0 * math.pi, max(8, math.ceil(2 * math.pi * r / step)), endpoint=False
        )
        return np.stack([n + r * np.cos(a), e + r * np.sin(a)], axis=1)
    pts = [tuple(map(float, q)) for q in (ob.polygon or ob.wall or [])]
    if ob.polygon is not None:
        pts.append(pts[0])
    out = []
    for a, b in itertools.pairwise(pts):
        t = np.linspace(0.0, 1.0, max(2, math.ceil(math.dist(a, b) / step) + 1))[:, None]
        out.append(np.array(a) + t * (np.array(b) - np.array(a)))
    return np.concatenate(out)


@settings(max_examples=50, deadline=None)
@given(first=obstacles(), second=obstacles())
def test_shape_distance_agrees_with_the_world_clearance(
    first: dict[str, Any], second: dict[str, Any]
) -> None:
    """The generator's exact distance between two obstacles is the smallest world
    clearance of either from points on the other's outline (to within the sampling
    step), and 0 when one lies inside the other."""
    step = 0.02
    s, t = (Obstacle.model_validate(o) for o in (first, second))
    exact = geometry.distance(geometry.shape_of(s), geometry.shape_of(t))
    assert exact == pytest.approx(geometry.distance(geometry.shape_of(t), geometry.shape_of(s)))
    sampled = min(
        min(World([one]).clearance(float(n), float(e)) for n, e in _boundary(other, step))
        for one, other in ((s, t), (t, s))
    )
    if sampled > 0.0:
        assert exact <= sampled + 1e-9
        assert exact >= sampled - step
    else:
        assert exact <= step


def test_distances_cover_containment_and_crossing() -> None:
    shape_of, distance = geometry.shape_of, geometry.distance
    box = shape_of(Obstacle.model_validate({"polygon": [[0, 0], [0, 4], [4, 4], [4, 0]]}))
    inner = shape_of(Obstacle.model_validate({"circle": {"center": [2, 2], "radius": 0.5}}))
    cross = shape_of(Obstacle.model_validate({"wall": [[-1, 2], [5, 2]]}))
    apart = shape_of(Obstacle.model_validate({"circle": {"center": [2, 7], "radius": 1}}))
    assert distance(box, inner) == 0.0
    assert distance(inner, box) == 0.0
    assert distance(box, cross) == 0.0
    assert distance(box, apart) == pytest.approx(2.0)
    assert geometry.point_distance((2.0, 2.0), box) == 0.0
    u = shape_of(Obstacle.model_validate({"wall": [[0, 3], [0, 0], [2.5, 0], [2.5, 3]]}))
    assert geometry.self_gap(u) == pytest.approx(2.5)


def test_clearance_inside_a_moving_polygon_is_zero_where_it_is_now() -> None:
    box = Obstacle.model_validate(
        {"polygon": [[0, 0], [0, 2], [2, 2], [2, 0]], "velocity": [1.0, 0.0]}
    )
    world = World([box])
    assert world.clearance(1.0, 1.0, 0.0) == 0.0
    assert world.clearance(1.0, 1.0, 5.0) == pytest.approx(4.0)  # it moved 5 m north
    assert world.clearance(6.0, 1.0, 5.0) == 0.0
