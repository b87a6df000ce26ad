"""core.tracking: random constant-velocity objects seen through noisy scans.

The velocity bound comes from the noise and the scan period only: the filter's own
steady-state covariance (a function of sigma_z, q and T), four standard deviations.
The association never swaps well-separated objects: track ids follow their objects.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.core.tracking import (
    TrackerParams,
    Tracks,
    clusters,
    ray_spacing,
    track,
    track_readings,
    velocity_sigma,
)

PERIOD_S = 0.1  # a 10 Hz lidar
PARAMS = TrackerParams()


def _disc_points(cx: float, cy: float, ox: float, oy: float, radius: float) -> np.ndarray:
    """The near half of a disc as seen from (ox, oy): 7 points on its visible arc."""
    toward = math.atan2(oy - cy, ox - cx)
    ang = toward + np.linspace(-1.2, 1.2, 7)
    return np.stack([cx + radius * np.cos(ang), cy + radius * np.sin(ang)], axis=1)


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 3),
    sigma=st.floats(0.005, 0.05),
)
def test_velocity_within_noise_bound_and_ids_never_swap(seed: int, n: int, sigma: float) -> None:
    rng = np.random.default_rng(seed)
    # Objects 4 m out at bearings 60 degrees apart, moving radially at -0.6 to 1.5 m/s and
    # across at up to 0.2 m/s, for 3 s: they stay 2.2 m out and apart in bearing (a
    # lidar sees one return per bearing: no object behind another), well separated
    # against the 0.8 m gate.
    bearing = np.radians(90.0 + 60.0 * (np.arange(n) - 1)) + rng.uniform(-0.1, 0.1, n)
    radial = np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
    across = np.stack([-radial[:, 1], radial[:, 0]], axis=1)
    start = 4.0 * radial
    vel = rng.uniform(-0.6, 1.5, n)[:, None] * radial + rng.uniform(-0.2, 0.2, n)[:, None] * across
    params = TrackerParams(range_m=12.0)  # they stay within range
    tracks = Tracks()
    first_ids: list[int] | None = None
    steps = 30
    for k in range(steps):
        t = k * PERIOD_S
        centres = start + vel * t
        gaps = np.hypot(*(centres[:, None, :] - centres[None, :, :]).transpose(2, 0, 1))
        assert n == 1 or gaps[~np.eye(n, dtype=bool)].min() > 1.5
        assert np.hypot(centres[:, 0], centres[:, 1]).min() > 2.0
        pts = np.concatenate([_disc_points(c[0], c[1], 0.0, 0.0, 0.15) for c in centres])
        pts = pts + rng.normal(0.0, sigma, pts.shape)
        tracks, _ = track(tracks, 0.0, 0.0, pts, PERIOD_S, params)
        assert tracks.size == n
        # Each object's track: the one nearest it (ids in the objects' order).
        nearest = np.argmin(
            np.hypot(*(centres[:, None, :] - tracks.x[None, :, :2]).transpose(2, 0, 1)), axis=1
        )
        ids = [int(i) for i in tracks.ids[nearest]]
        if first_ids is None:
            first_ids = ids
        assert ids == first_ids  # no swap: each object keeps its track
    # The centroid of a visible arc moves with the disc: its noise is sigma / sqrt(7)
    # at most sigma; the bound is the filter's own standard deviation, four times.
    est = tracks.x[nearest]
    err = np.hypot(est[:, 2] - vel[:, 0], est[:, 3] - vel[:, 1])
    bound = 4.0 * math.sqrt(2.0) * velocity_sigma(tracks)[nearest]
    assert (err <= bound).all(), (err, bound)
    # ... and that standard deviation is the CV filter's steady state for sigma_z =
    # 0.05 m, q = 0.5 and T = 0.1 s: 0.291 m/s per axis (the discrete Riccati equation,
    # scipy.linalg.solve_discrete_are), so the bound is 4 sqrt(2) x 0.291 = 1.65 m/s at
    # worst for a 3 s track: nothing in it depends on the run.
    assert velocity_sigma(tracks).max() <= 0.30


def test_repeated_scan_is_not_a_measurement() -> None:
    """The same scan handed over at every guidance tick (20 Hz guidance, 10 Hz lidar)
    does not read as stop-and-go: the velocity estimate stays at the object's."""
    tracks = Tracks()
    for k in range(40):
        t = (k // 2) * PERIOD_S  # each scan twice
        pts = _disc_points(1.0 * t, 3.0, 0.0, 0.0, 0.15)
        tracks, found = track(tracks, 0.0, 0.0, pts, 0.5 * PERIOD_S, PARAMS)
    assert tracks.size == 1
    assert tracks.x[0, 2] == pytest.approx(1.0, abs=0.1)
    assert found.size == 1 and found.reading_moving.all()


def test_static_wall_and_pillar_are_not_moving() -> None:
    """A wall's visible part is not an object; a static pillar has no velocity."""
    wall = np.stack([np.linspace(-3.0, 3.0, 40), np.full(40, 2.0)], axis=1)
    tracks = Tracks()
    for k in range(20):
        ox = 0.1 * k  # the rover drives along
        pillar = _disc_points(1.0, -2.0, ox, 0.0, 0.25)
        tracks, found = track(tracks, ox, 0.0, np.concatenate([wall, pillar]), 0.1, PARAMS)
    assert found.size == 0
    assert not found.reading_moving.any()


def test_clusters_split_at_gaps_and_join_across_the_seam() -> None:
    # Two groups, one straddling the bearing +-pi seam (west of the origin).
    west = np.array([[-3.0, 0.1], [-3.0, -0.1], [-3.0, 0.25], [-3.0, -0.25]])
    north = np.array([[0.0, 3.0], [0.2, 3.0]])
    order, labels = clusters(np.concatenate([west, north]), 0.0, 0.0, 0.4)
    groups = {frozenset(order[labels == k].tolist()) for k in np.unique(labels)}
    assert groups == {frozenset({0, 1, 2, 3}), frozenset({4, 5})}


def _sector_scan(
    x: float, y: float, psi: float, obstacle: np.ndarray, sectors: int, max_range: float
) -> tuple[np.ndarray, np.ndarray]:
    """A sector sensor (a lidar's OBSTACLE_DISTANCE): each sector reports the nearest
    point of ``obstacle`` (dense (M, 2) samples) within it, at the sector's centre
    bearing (relative to the heading psi)."""
    h = 2.0 * math.pi / sectors
    dx, dy = obstacle[:, 0] - x, obstacle[:, 1] - y
    rng = np.hypot(dx, dy)
    rel = np.mod(np.arctan2(dy, dx) - psi + 0.5 * h, 2.0 * math.pi)
    k = np.minimum((rel // h).astype(np.int64), sectors - 1)
    nearest = np.full(sectors, np.inf)
    np.minimum.at(nearest, k, rng)
    seen = nearest <= max_range
    return np.flatnonzero(seen) * h, nearest[seen]


def _wall_and_pillar(ang: float, offset: float, px: float, py: float) -> np.ndarray:
    """A 20 m wall along direction ``ang`` at ``offset`` to the left of the origin, and a
    0.25 m pillar at (px, py): dense samples (2 cm)."""
    t = np.arange(-10.0, 10.0, 0.02)
    c, s = math.cos(ang), math.sin(ang)
    wall = np.stack([t * c - offset * s, t * s + offset * c], axis=1)
    a = np.linspace(0.0, 2.0 * math.pi, 80, endpoint=False)
    pillar = np.stack([px + 0.25 * np.cos(a), py + 0.25 * np.sin(a)], axis=1)
    return np.concatenate([wall, pillar])


@settings(max_examples=60, deadline=None)
@given(
    sectors=st.sampled_from([8, 24, 36, 72]),
    speed=st.floats(0.0, 2.0),
    yaw_rate=st.floats(-1.0, 1.0),
    wall_ang=st.floats(-0.6, 0.6),
    offset=st.floats(0.8, 3.0),
    pillar=st.tuples(st.floats(0.5, 5.0), st.floats(-3.0, 0.0)),
)
def test_a_static_wall_and_pillar_seen_by_a_sector_sensor_never_move(
    sectors: int,
    speed: float,
    yaw_rate: float,
    wall_ang: float,
    offset: float,
    pillar: tuple[float, float],
) -> None:
    """The sparse-sensor guard (core.tracking): a rover driving and turning near a wall
    and a pillar, scanned by 8-, 24-, 36- and 72-sector sensors at 10 Hz and tracked
    at 20 Hz (each scan twice), never has either reported moving, while it stays
    0.3 m clear of both. Without the guard (the resolution and displacement tests in
    ``movers``) this fails: the wall's one-sector readings slide with the rover."""
    from smz_rover.core.tracking import track_readings

    obstacle = _wall_and_pillar(wall_ang, offset, *pillar)
    h = 2.0 * math.pi / sectors
    x = y = psi = 0.0
    tracks = Tracks()
    dt = 0.05
    bearings = distances = np.zeros(0)
    for k in range(80):  # 4 s
        if np.hypot(obstacle[:, 0] - x, obstacle[:, 1] - y).min() < 0.3:
            break
        if k % 2 == 0:
            scan_pose = (x, y, psi)
            sb, sd = _sector_scan(x, y, psi, obstacle, sectors, 8.0)
        # The scan's points re-expressed against the current pose (as the service does).
        wx = scan_pose[0] + sd * np.cos(sb + scan_pose[2])
        wy = scan_pose[1] + sd * np.sin(sb + scan_pose[2])
        bearings = np.arctan2(wy - y, wx - x) - psi
        distances = np.hypot(wx - x, wy - y)
        tracks, found = track_readings(
            tracks, x, y, psi, bearings, distances, dt, widths=np.full(sd.shape, h)
        )
        assert found.size == 0, (k, found)
        assert not found.reading_moving.any()
        x += speed * math.cos(psi) * dt
        y += speed * math.sin(psi) * dt
        psi += yaw_rate * dt


def test_a_pedestrian_seen_by_a_72_sector_lidar_is_moving() -> None:
    """The guard does not blind the tracker: a 0.3 m pedestrian crossing 3 m ahead at
    1 m/s, seen by a 72-sector lidar from a rover at 1 m/s, is moving within 1.5 s."""
    from smz_rover.core.tracking import track_readings

    a = np.linspace(0.0, 2.0 * math.pi, 60, endpoint=False)
    tracks = Tracks()
    h = 2.0 * math.pi / 72
    first = None
    for k in range(40):
        t = 0.05 * k
        x = 1.0 * t
        ped = np.stack([3.5 + 0.15 * np.cos(a), -2.0 + 1.0 * t + 0.15 * np.sin(a)], axis=1)
        sb, sd = _sector_scan(x, 0.0, 0.0, ped, 72, 8.0)
        tracks, found = track_readings(
            tracks, x, 0.0, 0.0, sb, sd, 0.05, widths=np.full(sd.shape, h)
        )
        if found.size and first is None:
            first = t
            assert found.vy[0] == pytest.approx(1.0, abs=0.5)
    assert first is not None and first <= 1.5, first


def _clusters_with_roll(
    points: np.ndarray, x: float, y: float, gap_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """``clusters`` computed with np.roll: the plain computation."""
    m = points.shape[0]
    order = np.argsort(np.arctan2(points[:, 1] - y, points[:, 0] - x)).astype(np.int64)
    pts = points[order]
    gaps = np.hypot(*(np.roll(pts, -1, axis=0) - pts).T)
    breaks = np.flatnonzero(gaps > gap_m)
    if breaks.size == 0:
        return order, np.zeros(m, dtype=np.int64)
    shift = int(breaks[-1]) + 1
    order = np.roll(order, -shift)
    starts = np.zeros(m, dtype=np.int64)
    starts[(breaks - shift + 1) % m] = 1
    starts[0] = 0
    return order, np.cumsum(starts).astype(np.int64)


def test_clusters_are_the_rolled_computation() -> None:
    """``clusters`` (slices and index arithmetic) gives the arrays of the same
    computation with np.roll. Broken on purpose (``order[shift - 1:]``), this fails."""
    rng = np.random.default_rng(5)
    for _ in range(300):
        m = int(rng.integers(1, 80))
        pts = rng.uniform(-3.0, 3.0, (m, 2))
        gap = float(rng.uniform(0.05, 2.0))
        got, want = clusters(pts, 0.1, -0.2, gap), _clusters_with_roll(pts, 0.1, -0.2, gap)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def test_readings_with_their_widths_skip_the_ray_spacing_bit_for_bit() -> None:
    """Every reading with a sector width: ``track_readings`` passes the widths as they
    are, which is what the spacing fallback gives then; tracks and movers equal to
    ``track`` fed the fallback's widths, scan after scan (a pedestrian crossing a
    72-sector scan). Broken on purpose (widths * (1 + 1e-12)), this fails."""
    bearings = np.radians(5.0 * np.arange(72))
    widths = np.full(72, math.radians(5.0))
    params = TrackerParams()
    fast, plain = Tracks(), Tracks()
    for k in range(40):
        px, py = 3.0, -2.0 + 0.05 * k
        pts = _disc_points(px, py, 0.0, 0.0, 0.25)
        d = np.full(72, 8.0 + 0.01 * k)  # the far wall moves too: no scan is a repeat
        ang = np.mod(np.arctan2(pts[:, 1], pts[:, 0]), 2.0 * math.pi)
        sector = np.round(ang / math.radians(5.0)).astype(int) % 72
        np.minimum.at(d, sector, np.hypot(pts[:, 0], pts[:, 1]))
        fast, moving = track_readings(fast, 0.0, 0.0, 0.0, bearings, d, 0.05, widths=widths)
        world = np.stack([d * np.cos(bearings), d * np.sin(bearings)], axis=1)
        h = np.where(widths > 0.0, widths, ray_spacing(bearings))
        plain, want = track(plain, 0.0, 0.0, world, 0.05, params, h)
        assert np.array_equal(fast.x, plain.x) and np.array_equal(fast.p, plain.p)
        assert np.array_equal(fast.slack, plain.slack) and np.array_equal(fast.ids, plain.ids)
        assert np.array_equal(moving.cx, want.cx)
        assert np.array_equal(moving.reading_moving, want.reading_moving)
    assert moving.size == 1  # the test saw the pedestrian move
