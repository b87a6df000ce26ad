"""Moving obstacles: range readings clustered into objects, tracked across scans.

Pure: tracks in, tracks out. Each step the readings (planar world points) are
clustered by a gap threshold in the order of their bearing around the rover, each
cluster is summarised by its centroid and radius, clusters are associated with the
tracks (gated nearest neighbour, cheapest pair first) and each track runs a
constant-velocity Kalman filter (numpy, batched over the tracks; the gain solves
with ``numpy.linalg.solve``).

The CV model, per axis: state (p, v), p' = v, v' = white acceleration of spectral
density q; over dt, F = [[1, dt], [0, 1]] and Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]];
the measurement is the centroid, z = p + noise of standard deviation sigma_z.

A scan repeated to the guidance (the sensors are slower than the ticks: the same
points re-expressed against a new pose) is not a new measurement: the tracks are
only predicted then, so that a 10 Hz lidar under 20 Hz guidance does not read as
stop-and-go.

What counts as a moving object: a track updated at least ``min_hits`` times, small
(radius <= ``max_radius_m``: a wall's visible part slides as the rover drives by and
would read as motion) and faster than ``moving_speed_m_s`` and than three of its own
velocity standard deviations; and whose motion the sensor's angular resolution cannot
explain (the sparse-sensor guard):

- Resolved: the width w = rho h of each of its readings' sectors (h the sector's
  angular width, or the rays' spacing; rho the reading's range) is at most ``gap_m``.
  A coarser sensor leaves a surface's readings further apart than the clustering gap,
  so a wall seen through it is a row of one-reading "objects" that slide along it with
  the rover: an object seen in too few sectors cannot be told from a surface, and is
  not moving (the filter and the SMZ still treat its readings as static obstacles).
- Displaced beyond the sector geometry: a sector's reading sits on the sector's centre
  line at the range of the nearest point in the sector, so it is within w/2 of a point
  of the obstacle (the chord 2 rho sin(h/4) <= rho h / 2); a static object of radius
  a has every reading, and so every centroid of its readings, within w/2 + a of its
  centre, whatever the rover does. Any two centroids of a static object are therefore
  within 2 max(w/2 + a) (the track's ``slack``) of each other: a track is moving only
  once its last centroid is further than 2 slack + 3 sigma_z from its first
  (``anchor``). Soundness: a static compact object is never reported moving; the cost
  is a later detection (a pedestrian at 4 m through a 5 degree lidar: 0.8 m of travel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_EMPTY2 = np.zeros((0, 2))


@dataclass(frozen=True, slots=True)
class TrackerParams:
    gap_m: float = 0.4  # consecutive points further apart than this start a new cluster
    range_m: float = 5.0  # clusters beyond this distance from the rover are not tracked
    gate_m: float = 0.8  # association gate around a track's predicted position
    sigma_z_m: float = 0.05  # centroid noise (sensor noise and the visible part sliding)
    accel_psd: float = 0.5  # q, (m/s^2)^2 / Hz: how hard an object may change its velocity
    speed_prior_m_s: float = 2.0  # a new track's velocity standard deviation
    coast_s: float = 0.5  # a track not updated for this long is dropped
    min_hits: int = 5
    max_radius_m: float = 0.8
    moving_speed_m_s: float = 0.25
    sigmas: float = 3.0  # how far beyond its bound an object's motion must be


@dataclass(frozen=True, slots=True)
class Tracks:
    """Tracked objects: state (N, 4) = (x, y, vx, vy), covariance (N, 4, 4)."""

    x: FloatArray = field(default_factory=lambda: np.zeros((0, 4)))
    p: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    radius: FloatArray = field(default_factory=lambda: np.zeros(0))
    hits: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    stale_s: FloatArray = field(default_factory=lambda: np.zeros(0))  # since last update
    ids: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    next_id: int = 0
    last_scan: FloatArray = field(default_factory=lambda: _EMPTY2)  # to tell a repeat
    pending_s: float = 0.0  # since the last new scan: the prediction is deferred to the next
    found: Movers | None = None  # the moving objects at the last new scan
    probe: tuple[float, ...] = ()  # a few of the last scan's points (``track_readings``)
    anchor: FloatArray = field(default_factory=lambda: _EMPTY2)  # (N, 2): first centroid
    last_z: FloatArray = field(default_factory=lambda: _EMPTY2)  # (N, 2): last centroid
    slack: FloatArray = field(default_factory=lambda: np.zeros(0))  # max of w/2 + a
    width: FloatArray = field(default_factory=lambda: np.zeros(0))  # w at the last update

    @property
    def size(self) -> int:
        return int(self.x.shape[0])


@dataclass(frozen=True, slots=True)
class Movers:
    """The moving objects now: centre, velocity, radius, velocity std; and, per reading
    passed to ``track``, whether it belongs to one of them."""

    cx: FloatArray
    cy: FloatArray
    vx: FloatArray
    vy: FloatArray
    radius: FloatArray
    sigma_v: FloatArray
    reading_moving: npt.NDArray[np.bool_]

    @property
    def size(self) -> int:
        return int(self.cx.shape[0])


def clusters(points: FloatArray, x: float, y: float, gap_m: float) -> tuple[IntArray, IntArray]:
    """Cluster labels of (M, 2) points around (x, y): sorted by bearing, split where two
    consecutive points (cyclically) are more than ``gap_m`` apart. Returns (order,
    labels of the sorted points); labels run 0..K-1 along the sorted order."""
    m = points.shape[0]
    if m == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.argsort(np.arctan2(points[:, 1] - y, points[:, 0] - x)).astype(np.int64)
    pts = points[order]
    gaps = np.hypot(*(np.concatenate((pts[1:], pts[:1])) - pts).T)  # i -> i + 1, last -> first
    breaks = np.flatnonzero(gaps > gap_m)
    if breaks.size == 0:
        return order, np.zeros(m, dtype=np.int64)
    # Start just after a break, so that a cluster straddling the sort's seam stays whole.
    shift = int(breaks[-1]) + 1
    order = np.concatenate((order[shift:], order[:shift]))
    starts = np.zeros(m, dtype=np.int64)
    starts[(breaks - shift + 1) % m] = 1
    starts[0] = 0
    labels = np.cumsum(starts).astype(np.int64)
    return order, labels


def _models(dt: float, q: float) -> tuple[FloatArray, FloatArray]:
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    qm = np.zeros((4, 4))
    qm[0, 0] = qm[1, 1] = dt**3 / 3.0
    qm[0, 2] = qm[2, 0] = qm[1, 3] = qm[3, 1] = dt**2 / 2.0
    qm[2, 2] = qm[3, 3] = dt
    return f, q * qm


def predict(tracks: Tracks, dt: float, params: TrackerParams) -> Tracks:
    if tracks.size == 0 or dt <= 0.0:
        return tracks
    f, q = _models(dt, params.accel_psd)
    return replace(tracks, x=tracks.x @ f.T, p=f @ tracks.p @ f.T + q, stale_s=tracks.stale_s + dt)


def associate(
    predicted: FloatArray, measured: FloatArray, gate: FloatArray
) -> tuple[IntArray, IntArray]:
    """Gated nearest neighbour, cheapest pair first: (track indices, cluster indices)."""
    if predicted.shape[0] == 0 or measured.shape[0] == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e
    d = np.hypot(
        predicted[:, None, 0] - measured[None, :, 0], predicted[:, None, 1] - measured[None, :, 1]
    )
    ti, ci = np.nonzero(d <= gate[:, None])
    rank = np.argsort(d[ti, ci], kind="stable")
    used_t: set[int] = set()
    used_c: set[int] = set()
    out_t: list[int] = []
    out_c: list[int] = []
    for k in rank:
        a, b = int(ti[k]), int(ci[k])
        if a in used_t or b in used_c:
            continue
        used_t.add(a)
        used_c.add(b)
        out_t.append(a)
        out_c.append(b)
    return np.array(out_t, dtype=np.int64), np.array(out_c, dtype=np.int64)


def track(
    tracks: Tracks,
    x: float,
    y: float,
    points: FloatArray,
    dt: float,
    params: TrackerParams,
    widths: FloatArray | None = None,
) -> tuple[Tracks, Movers]:
    """One step: predict by dt, then (for a new scan) cluster, associate and update.
    ``points``: the readings as (M, 2) planar world points; (x, y): the rover;
    ``widths``: each reading's angular width h, rad (None: 0, exact rays)."""
    last = tracks.last_scan
    if (
        tracks.found is not None
        and tracks.pending_s + dt <= params.coast_s  # else measured again: tracks age
        and points.shape == last.shape
        and (points.size == 0 or float(np.abs(points - last).max()) <= 1e-6)
    ):
        return _coast(tracks, dt)
    tracks = predict(tracks, tracks.pending_s + dt, params)
    labels_per_point = np.full(points.shape[0], -1, dtype=np.int64)
    h = np.zeros(points.shape[0]) if widths is None else widths
    tracks = _update(tracks, x, y, points, params, labels_per_point, h)
    keep = tracks.stale_s <= params.coast_s
    if not keep.all():
        remap = np.cumsum(keep) - 1
        has = labels_per_point >= 0
        gone = has & ~keep[np.where(has, labels_per_point, 0)]
        labels_per_point = np.where(has, remap[np.where(has, labels_per_point, 0)], -1)
        labels_per_point[gone] = -1
        tracks = _take(tracks, keep)
    found = movers(tracks, labels_per_point, params)
    return replace(tracks, pending_s=0.0, found=found), found


def _coast(tracks: Tracks, dt: float) -> tuple[Tracks, Movers]:
    """The same scan again: no measurement; the objects move on by their velocity.
    (Built field by field: ``dataclasses.replace`` costs more than a repeat's test.)"""
    assert tracks.found is not None
    pending = tracks.pending_s + dt
    found = tracks.found
    if found.size:
        found = replace(found, cx=found.cx + found.vx * pending, cy=found.cy + found.vy * pending)
    t = tracks
    coasted = Tracks(
        t.x,
        t.p,
        t.radius,
        t.hits,
        t.stale_s,
        t.ids,
        t.next_id,
        t.last_scan,
        pending,
        t.found,
        t.probe,
        t.anchor,
        t.last_z,
        t.slack,
        t.width,
    )
    return coasted, found


def _take(tracks: Tracks, keep: npt.NDArray[np.bool_]) -> Tracks:
    return replace(
        tracks,
        x=tracks.x[keep],
        p=tracks.p[keep],
        radius=tracks.radius[keep],
        hits=tracks.hits[keep],
        stale_s=tracks.stale_s[keep],
        ids=tracks.ids[keep],
        anchor=tracks.anchor[keep],
        last_z=tracks.last_z[keep],
        slack=tracks.slack[keep],
        width=tracks.width[keep],
    )


def _update(
    tracks: Tracks,
    x: float,
    y: float,
    points: FloatArray,
    params: TrackerParams,
    labels_per_point: IntArray,
    widths: FloatArray,
) -> Tracks:
    rho = np.hypot(points[:, 0] - x, points[:, 1] - y)
    near = rho <= params.range_m
    idx = np.flatnonzero(near)
    pts = points[idx]
    order, labels = clusters(pts, x, y, params.gap_m)
    k = int(labels[-1]) + 1 if labels.size else 0
    if k:
        sorted_pts = pts[order]
        counts = np.bincount(labels, minlength=k).astype(np.float64)
        cx = np.bincount(labels, sorted_pts[:, 0], k) / counts
        cy = np.bincount(labels, sorted_pts[:, 1], k) / counts
        spread = np.hypot(sorted_pts[:, 0] - cx[labels], sorted_pts[:, 1] - cy[labels])
        rad = np.zeros(k)
        np.maximum.at(rad, labels, spread)
        w = np.zeros(k)  # each cluster's widest sector at its range, rho h
        np.maximum.at(w, labels, (rho[idx] * widths[idx])[order])
        z = np.stack([cx, cy], axis=1)
        label_of = np.full(points.shape[0], -1, dtype=np.int64)
        label_of[idx[order]] = labels
        alone = _isolated(points, x, y, rho, widths, label_of, k, params.max_radius_m)
    else:
        z, rad, w = _EMPTY2, np.zeros(0), np.zeros(0)
        alone = np.zeros(0, dtype=np.bool_)
    speed = np.hypot(tracks.x[:, 2], tracks.x[:, 3]) if tracks.size else np.zeros(0)
    gate = params.gate_m + speed * tracks.stale_s
    ti, ci = associate(tracks.x[:, :2], z, gate)
    xs, ps = tracks.x.copy(), tracks.p.copy()
    if ti.size:
        r = params.sigma_z_m**2 * np.eye(2)
        pt = ps[ti]
        s = pt[:, :2, :2] + r
        gain = np.swapaxes(np.linalg.solve(s, pt[:, :2, :]), 1, 2)  # P H^T S^-1, (n, 4, 2)
        innov = z[ci] - xs[ti, :2]
        xs[ti] = xs[ti] + (gain @ innov[:, :, None])[:, :, 0]
        ps[ti] = pt - gain @ pt[:, :2, :]
    hits = tracks.hits.copy()
    hits[ti] += 1
    stale = tracks.stale_s.copy()
    stale[ti] = 0.0
    radius = tracks.radius.copy()
    radius[ti] = rad[ci]
    last_z = tracks.last_z.copy()
    last_z[ti] = z[ci]
    width = tracks.width.copy()
    width[ti] = w[ci]
    # The displacement test counts from a centroid seen whole (``_isolated``): not seen
    # whole, the track starts again (slack inf: no anchor), and its next whole centroid
    # is the anchor.
    slack, anchor = tracks.slack.copy(), tracks.anchor.copy()
    whole = alone[ci]
    restart = whole & np.isinf(slack[ti])
    anchor[ti[restart]] = z[ci[restart]]
    grown = np.maximum(np.where(restart, 0.0, slack[ti]), 0.5 * w[ci] + rad[ci])
    slack[ti] = np.where(whole, grown, np.inf)
    # New tracks for the clusters left over that could be an object (not a wall's part).
    is_new = rad <= params.max_radius_m
    is_new[ci] = False
    fresh = np.flatnonzero(is_new)
    n_new = fresh.size
    x_new = np.zeros((n_new, 4))
    x_new[:, :2] = z[fresh]
    p_new = np.zeros((n_new, 4, 4))
    p_new[:, 0, 0] = p_new[:, 1, 1] = params.sigma_z_m**2
    p_new[:, 2, 2] = p_new[:, 3, 3] = params.speed_prior_m_s**2
    out = Tracks(
        np.concatenate([xs, x_new]),
        np.concatenate([ps, p_new]),
        np.concatenate([radius, rad[fresh]]),
        np.concatenate([hits, np.ones(n_new, dtype=np.int64)]),
        np.concatenate([stale, np.zeros(n_new)]),
        np.concatenate([tracks.ids, tracks.next_id + np.arange(n_new, dtype=np.int64)]),
        tracks.next_id + n_new,
        points.copy(),
        anchor=np.concatenate([anchor, z[fresh]]),
        last_z=np.concatenate([last_z, z[fresh]]),
        slack=np.concatenate([slack, np.where(alone[fresh], 0.5 * w[fresh] + rad[fresh], np.inf)]),
        width=np.concatenate([width, w[fresh]]),
    )
    # Each reading's track (-1: beyond range or none).
    if k:
        track_of_cluster = np.full(k, -1, dtype=np.int64)
        track_of_cluster[ci] = ti
        track_of_cluster[fresh] = tracks.size + np.arange(n_new)
        labels_per_point[idx[order]] = track_of_cluster[labels]
    return out


def _isolated(
    points: FloatArray,
    x: float,
    y: float,
    rho: FloatArray,
    widths: FloatArray,
    label_of: IntArray,
    k: int,
    max_radius_m: float,
) -> npt.NDArray[np.bool_]:
    """Per cluster: seen whole, i.e. the object does not reach into the sectors beside
    it. A sector reports its nearest point, so an object of radius <= max_radius_m
    reaching into a neighbouring sector would put that sector's reading within
    2 max_radius_m beyond the cluster's farthest reading; a neighbour (a reading of
    another cluster, or untracked, within 1.5 sector widths in bearing) that near means
    the cluster may be part of a surface (a wall's one-sector piece slides along it as
    the rover moves or turns). An empty neighbouring sector, or a farther reading, does
    not."""
    m = points.shape[0]
    alone = np.ones(k, dtype=np.bool_)
    if m < 2:
        return alone
    far = np.zeros(k)
    has = label_of >= 0
    np.maximum.at(far, label_of[has], rho[has])
    ang = np.arctan2(points[:, 1] - y, points[:, 0] - x)
    order = np.argsort(ang)
    a, lab, r, h = ang[order], label_of[order], rho[order], widths[order]
    for step in (1, -1):
        nb = (np.arange(m) + step) % m
        gap = np.abs(np.mod(a[nb] - a + math.pi, 2.0 * math.pi) - math.pi)
        mine = lab >= 0
        blocks = (
            mine
            & (lab[nb] != lab)
            & (gap <= 1.5 * np.maximum(h, h[nb]))
            & (r[nb] <= far[np.where(mine, lab, 0)] + 2.0 * max_radius_m)
        )
        alone[lab[blocks]] = False
    return alone


def movers(tracks: Tracks, track_of_point: IntArray, params: TrackerParams) -> Movers:
    """The tracks that count as moving objects (module docstring)."""
    if tracks.size == 0:
        e = np.zeros(0)
        return Movers(e, e, e, e, e, e, np.zeros(track_of_point.shape[0], dtype=np.bool_))
    speed = np.hypot(tracks.x[:, 2], tracks.x[:, 3])
    sigma_v = velocity_sigma(tracks)
    shift = np.hypot(*(tracks.last_z - tracks.anchor).T)
    moving = (
        (tracks.hits >= params.min_hits)
        & (tracks.radius <= params.max_radius_m)
        & (speed > params.moving_speed_m_s)
        & (speed > params.sigmas * sigma_v)
        # The sparse-sensor guard (module docstring): resolved, and displaced beyond
        # what the sector geometry explains for a static object.
        & (tracks.width <= params.gap_m)
        & (shift > 2.0 * tracks.slack + params.sigmas * params.sigma_z_m)
    )
    reading_moving = np.zeros(track_of_point.shape[0], dtype=np.bool_)
    has = track_of_point >= 0
    reading_moving[has] = moving[track_of_point[has]]
    m = tracks.x[moving]
    return Movers(
        m[:, 0], m[:, 1], m[:, 2], m[:, 3], tracks.radius[moving], sigma_v[moving], reading_moving
    )


def velocity_sigma(tracks: Tracks) -> FloatArray:
    """Each track's velocity standard deviation (the larger axis), m/s."""
    return np.sqrt(np.maximum(tracks.p[:, 2, 2], tracks.p[:, 3, 3]))


TRACKER = TrackerParams()


def track_readings(
    tracks: Tracks,
    x: float,
    y: float,
    psi: float,
    bearings: FloatArray,
    distances: FloatArray,
    dt: float,
    rover_from: int | None = None,
    params: TrackerParams = TRACKER,
    widths: FloatArray | None = None,
) -> tuple[Tracks, Movers]:
    """``track`` on readings relative to the pose (x, y, psi); those from ``rover_from``
    on are other rovers' points (core.fleet), not tracked here (never moving).
    ``widths``: each reading's sector width, rad; without them (or where 0: rays), the
    scan's ray spacing (``ray_spacing``)."""
    n = distances.shape[0] if rover_from is None else min(rover_from, distances.shape[0])
    # A repeated scan is told by two of its points in plain floats (building all the
    # world points costs more than the rest of a repeat); ``track`` checks them all.
    probe: tuple[float, ...] = ()
    if n:
        b, d = bearings.item(0) + psi, distances.item(0)
        probe = (x + d * math.cos(b), y + d * math.sin(b))
        b, d = bearings.item(n - 1) + psi, distances.item(n - 1)
        probe += (x + d * math.cos(b), y + d * math.sin(b), float(n))
    old = tracks.probe
    if (
        tracks.found is not None
        and len(old) == len(probe)
        and (not probe or max(abs(p - q) for p, q in zip(probe, old, strict=True)) <= 1e-6)
        and tracks.pending_s + dt <= params.coast_s
    ):
        tracks, found = _coast(tracks, dt)
    else:
        ang = bearings[:n] + psi
        pts = np.stack([x + distances[:n] * np.cos(ang), y + distances[:n] * np.sin(ang)], axis=1)
        if widths is not None and bool((widths[:n] > 0.0).all()):
            h = widths[:n].astype(np.float64)  # every reading has its width: no spacing
        else:
            spacing = ray_spacing(bearings[:n])
            h = (
                np.full(n, spacing)
                if widths is None
                else np.where(widths[:n] > 0.0, widths[:n], spacing)
            )
        tracks, found = track(tracks, x, y, pts, dt, params, h)
        tracks = replace(tracks, probe=probe)
    if n < distances.shape[0]:
        pad = np.zeros(distances.shape[0] - n, dtype=np.bool_)
        found = replace(found, reading_moving=np.concatenate([found.reading_moving, pad]))
    return tracks, found


def ray_spacing(bearings: FloatArray) -> float:
    """The rays' angular spacing: the smallest gap between consecutive distinct bearings
    (cyclically), rad; 0 with fewer than two (nothing to tell it from)."""
    if bearings.shape[0] < 2:
        return 0.0
    b = np.sort(np.mod(bearings, 2.0 * math.pi))
    gaps = np.diff(np.append(b, b[0] + 2.0 * math.pi))
    gaps = gaps[gaps > 1e-6]
    return float(gaps.min()) if gaps.size else 0.0
