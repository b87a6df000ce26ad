"""The lidar's sector minima against discs, computed only where a disc can matter.

``geometry.sector_min`` evaluates every (ray, disc) and (sector, candidate point)
pair: for a 72-sector scan of a 326-cylinder BARN world, 144 x 326 ray tests and
72 x 326 sector tests, most of them misses. A disc at distance ``dist`` with radius
``r`` subtends ``+- asin(r / dist)``, a few sectors; beyond the lidar's range it is
reported as nothing. ``SectorLayout.sector_min`` keeps the discs within range, works
out from each disc's bearing which edge rays and which sectors it can touch (with a
sector of slack each side), and evaluates only those pairs with the kernel's own
formulas and the kernel's ray projections, so every distance is the kernel's, bit
for bit. Segments go through the kernel unchanged.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from smz_rover.world import geometry

FloatArray = geometry.FloatArray
IntArray = npt.NDArray[np.intp]

_RANGE_SLACK_M = 1e-6  # a disc whose nearest point is this far past the range cannot count


class SectorLayout:
    """Sectors ``yaw_j = yaw_0 + j * increment`` (j < n, radians, from the nose) of
    half-width ``half_width`` <= increment / 2, on a ring of ``round(2 pi / increment)``
    (a scan may cover part of the ring)."""

    def __init__(self, yaw: FloatArray, increment_rad: float, half_width_rad: float) -> None:
        self.yaw = yaw
        self.n = int(yaw.shape[0])
        self.increment = increment_rad
        self.half = half_width_rad
        ring = 2.0 * math.pi / increment_rad if increment_rad > 0.0 else 0.0
        self.ring = round(ring)
        # The fast path needs a whole number of sectors on the ring, a scan that does
        # not wrap onto itself, sectors no wider than their spacing and yaws that do
        # step by the increment (it finds a sector from its index).
        steps = np.diff(yaw)
        self.fast = (
            increment_rad > 0.0
            and abs(ring - self.ring) < 1e-6
            and 0 < self.n <= self.ring
            and 0.0 < half_width_rad <= increment_rad / 2.0 + 1e-12
            and bool(np.all(np.abs(steps - increment_rad) <= 1e-9))
        )

    def sector_min(
        self,
        north: float,
        east: float,
        heading: float,
        max_range: float,
        geo: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    ) -> FloatArray:
        """``geometry.sector_min(north, east, heading + yaw, half_width, max_range, *geo)``."""
        a, b, c, r = geo
        centres = heading + self.yaw
        if not self.fast:
            return geometry.sector_min(north, east, centres, self.half, max_range, a, b, c, r)
        out = self._discs(north, east, centres, max_range, c, r)
        if a.shape[0]:
            none = np.zeros((0, 2))
            segs = geometry.sector_min(
                north, east, centres, self.half, max_range, a, b, none, np.zeros(0)
            )
            out = np.minimum(out, segs)
        return out

    def _indices(
        self, start: FloatArray, stop: FloatArray, base: float
    ) -> tuple[IntArray, IntArray]:
        """(owner, j): every index j whose angle ``base + j * increment`` may lie in
        [start, stop] of its owner, with one index of slack each side, wrapped onto the
        ring and kept below n."""
        inc = self.increment
        two_pi = 2.0 * math.pi
        lo0 = np.mod(start - base, two_pi)
        lo = np.floor(lo0 / inc).astype(np.intp) - 1
        hi = np.floor((lo0 + (stop - start)) / inc).astype(np.intp) + 2
        counts = np.minimum(hi - lo + 1, self.ring)
        owner = np.repeat(np.arange(start.shape[0], dtype=np.intp), counts)
        first = np.cumsum(counts) - counts
        j = lo[owner] + (np.arange(owner.shape[0], dtype=np.intp) - first[owner])
        j = np.mod(j, self.ring)
        keep = j < self.n
        return owner[keep], j[keep]

    def _discs(
        self,
        north: float,
        east: float,
        centres: FloatArray,
        max_range: float,
        c: FloatArray,
        r: FloatArray,
    ) -> FloatArray:
        n = self.n
        out = np.full(n, np.inf)
        if not c.shape[0]:
            return out
        h = self.half
        o = np.array([north, east])
        oc_all = c - o
        dist_all = np.hypot(oc_all[:, 0], oc_all[:, 1])
        near = dist_all - r <= max_range + _RANGE_SLACK_M
        if not near.any():
            return out
        oc, dist, rk = oc_all[near], dist_all[near], r[near]
        dist2 = np.einsum("ij,ij->i", oc, oc)
        if (dist2 <= rk**2).any() or (dist <= rk).any():
            # Inside a disc: every ray starts in it and every sector has a point at 0.
            return np.zeros(n)
        # Candidate nearest points (the kernel's), each against the sectors around its
        # bearing; the sectors' edge rays, each against the discs whose angular extent
        # it may cross. One index search for the three, all counted from the first
        # edge ray's angle: sector j's centre is h further, its right edge 2 h.
        scale = np.maximum(dist - rk, 0.0) / dist
        pts = oc * scale[:, None]
        rng = np.hypot(pts[:, 0], pts[:, 1])
        bearing = np.arctan2(pts[:, 1], pts[:, 0])
        centre_bearing = np.arctan2(oc[:, 1], oc[:, 0])
        spread = np.arcsin(np.minimum(rk / dist, 1.0))
        lo, hi = centre_bearing - spread, centre_bearing + spread
        edges = np.concatenate([centres - h, centres + h])
        kn = bearing.shape[0]
        owner, j = self._indices(
            np.concatenate([bearing - 2.0 * h, lo, lo - 2.0 * h]),
            np.concatenate([bearing, hi, hi - 2.0 * h]),
            float(edges[0]),
        )
        split = int(np.searchsorted(owner, kn))
        k = owner[:split]
        jc = j[:split]
        off = (bearing[k] - centres[jc] + np.pi) % (2.0 * np.pi) - np.pi
        inside = np.abs(off) <= h
        np.minimum.at(out, jc[inside], rng[k[inside]])
        # The rays' projections come from the kernel's own product (BLAS rounds by the
        # matrix's shape: a product of the near discs alone would differ in the last
        # bits, and a near-tangent ray's distance far more).
        d = np.stack([np.cos(edges), np.sin(edges)], axis=1)
        proj_all = d @ oc_all.T
        block = owner[split:] // kn  # 1: the sectors' left edges, 2: their right edges
        k = owner[split:] - block * kn
        js = j[split:]
        proj = proj_all[js + (block - 1) * n, np.flatnonzero(near)[k]]
        disc = rk[k] ** 2 - (dist2[k] - proj**2)
        t_hit = proj - np.sqrt(np.maximum(disc, 0.0))  # where disc < 0 it is not used
        ok = (disc >= 0.0) & (t_hit >= 0.0)
        np.minimum.at(out, js[ok], t_hit[ok])
        out[out > max_range] = np.inf
        return out
