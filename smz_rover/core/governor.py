"""The speed governor (issue 18): along a planned path, the fastest speed whose SMZ fits.

The SMZ needs a passage of half width r_S(u) (SPEC 4.5, with issue 15's terms):

    r_S(u) = (Y_max(u) + B_S + u (T_lag + T_turn) + u tau) / (1 - 4 sin(h/2))

``core.design`` computes it at one cruise speed; ``speed_table`` evaluates it at
several (Y_max(u) from the closed-loop simulation at each), and between table speeds
r_S is interpolated linearly on its running maximum (non-decreasing in u; below the
lowest table speed it is the lowest speed's r_S, an over-estimate). At each sample of
the path the governor picks the largest u <= cap with r_S(u) + u x extra_lag <= the
clearance there (the clearance on a passage's centre line is its half width), never
below ``crawl``: where even the crawl's r_S does not fit, the speed is the crawl and
the sample is reported uncertified (the safety filter still certifies every command).
A braking pass then makes every speed reachable from the one before it at ``decel``:
u(s)^2 <= u(s')^2 + 2 a (s' - s) for every s' > s.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from smz_rover.core.design import SensingResponse, design
from smz_rover.core.params import Gains, Limits, Vehicle

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class SpeedTable:
    """r_S and Y_max at increasing speeds (m/s, m)."""

    speeds_m_s: tuple[float, ...]
    y_max_m: tuple[float, ...]
    r_s_m: tuple[float, ...]

    def __post_init__(self) -> None:
        u = self.speeds_m_s
        if len(u) < 1 or len(self.r_s_m) != len(u) or len(self.y_max_m) != len(u):
            raise ValueError(f"speed table: {len(u)} speeds, {len(self.r_s_m)} r_S values")
        if any(not b > a for a, b in itertools.pairwise(u)) or not u[0] > 0.0:
            raise ValueError(f"speed table: speeds {u} must be positive and increasing")

    @property
    def envelope(self) -> FloatArray:
        """r_S at the table speeds, made non-decreasing (running maximum)."""
        return np.maximum.accumulate(np.asarray(self.r_s_m, dtype=np.float64))


def speed_table(
    vehicle: Vehicle,
    gains: Gains,
    limits: Limits,
    speeds_m_s: Sequence[float],
    y_max_source: str = "closed_loop",
    sensing: SensingResponse | None = None,
) -> SpeedTable:
    """``core.design`` at each speed (each a closed-loop simulation: seconds, cached)."""
    speeds = tuple(sorted(float(u) for u in speeds_m_s))
    sensing = sensing if sensing is not None else SensingResponse()
    reports = [
        design(vehicle, gains, replace(limits, cruise_speed_m_s=u), y_max_source, sensing)
        for u in speeds
    ]
    return SpeedTable(speeds, tuple(r.y_max_m for r in reports), tuple(r.r_s_m for r in reports))


def r_s_at(table: SpeedTable, u: FloatArray | float, extra_lag_s: float = 0.0) -> FloatArray:
    """r_S(u) from the table, plus u x extra_lag_s (a measured link latency beyond the
    design's: the service grows r_S by the same rule)."""
    uu = np.asarray(u, dtype=np.float64)
    base = np.interp(uu, np.asarray(table.speeds_m_s), table.envelope)
    return np.asarray(base + uu * extra_lag_s, dtype=np.float64)


def max_speed_for(
    table: SpeedTable, clearance_m: FloatArray, cap_m_s: float, extra_lag_s: float = 0.0
) -> FloatArray:
    """The largest u in [0, cap] (0 when none) with r_S(u) <= clearance, per sample.
    Above the last table speed r_S is taken constant: keep the cap within the table."""
    c = np.asarray(clearance_m, dtype=np.float64)
    u_tab = np.asarray(table.speeds_m_s, dtype=np.float64)
    top = min(cap_m_s, float(u_tab[-1]))
    knots = np.unique(np.concatenate([u_tab[u_tab < top], [top]]))
    r = r_s_at(table, knots, extra_lag_s)
    # r is non-decreasing in u: the last knot with r <= c, then along its segment.
    i = np.searchsorted(r, c, side="right") - 1
    out = np.zeros(c.shape)
    ok = i >= 0
    last = len(knots) - 1
    at_top = ok & (i == last)
    out[at_top] = knots[last]
    mid = ok & (i < last)
    j = i[mid]
    r0, r1 = r[j], r[j + 1]
    rise = np.where(r1 > r0, r1 - r0, np.inf)
    t = np.clip((c[mid] - r0) / rise, 0.0, 1.0)
    out[mid] = knots[j] + t * (knots[j + 1] - knots[j])
    return out


@dataclass(frozen=True, slots=True)
class SpeedProfile:
    s_m: FloatArray
    speed_m_s: FloatArray
    r_s_m: FloatArray  # r_S at the governed speed
    certified: BoolArray  # r_S(u) <= clearance at the sample

    @property
    def now_m_s(self) -> float:
        """The speed to command at the path's start (the rover)."""
        return float(self.speed_m_s[0]) if self.speed_m_s.size else 0.0


def speed_profile(
    s_m: FloatArray,
    clearance_m: FloatArray,
    table: SpeedTable,
    cap_m_s: float,
    crawl_m_s: float,
    decel_m_s2: float,
    extra_lag_s: float = 0.0,
) -> SpeedProfile:
    """Governed speeds at the samples (s, clearance) of a path (``planner.search``)."""
    if not 0.0 < crawl_m_s <= cap_m_s or not decel_m_s2 > 0.0:
        raise ValueError(
            f"governor: crawl_m_s = {crawl_m_s}, cap_m_s = {cap_m_s}, decel = {decel_m_s2}: "
            "need 0 < crawl <= cap and decel > 0"
        )
    s = np.asarray(s_m, dtype=np.float64)
    c = np.asarray(clearance_m, dtype=np.float64)
    u = np.maximum(max_speed_for(table, c, cap_m_s, extra_lag_s), crawl_m_s)
    if s.size:
        # u(s)^2 <= min over s' >= s of (u(s')^2 + 2 a s') - 2 a s: a reversed running min.
        two_a = 2.0 * decel_m_s2
        reach = np.minimum.accumulate((u * u + two_a * s)[::-1])[::-1] - two_a * s
        u = np.sqrt(np.maximum(reach, crawl_m_s * crawl_m_s))
    r = r_s_at(table, u, extra_lag_s)
    return SpeedProfile(s, u, r, np.asarray(r <= c + 1e-12))


def narrowest_passage(table: SpeedTable, crawl_m_s: float, extra_lag_s: float = 0.0) -> float:
    """2 r_S at the crawl speed: the narrowest passage the SMZ is certified through."""
    return 2.0 * float(r_s_at(table, crawl_m_s, extra_lag_s))


def default_speeds(cap_m_s: float, crawl_m_s: float, count: int = 6) -> tuple[float, ...]:
    """Table speeds from the crawl to the cap, denser at low speed (where passages are
    narrow): crawl x (cap / crawl)^(i / (count - 1))."""
    if count < 2 or not 0.0 < crawl_m_s < cap_m_s:
        return (cap_m_s,)
    ratio = cap_m_s / crawl_m_s
    return tuple(crawl_m_s * ratio ** (i / (count - 1)) for i in range(count))
