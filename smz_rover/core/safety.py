"""The clearance certificate: a safety filter, the last stage before the setpoint.

The SMZ (core.smz) plans the motion; this filter is what the clearance B_S rests on.
It takes the requested (u, r), the range readings as *sectors* (each placed at the
pose of its own scan), the rover's velocity and the autopilot's response, and returns
the admissible command nearest to the request.

Known free space
----------------
A sector reading at distance d over the bearings [a - h, a + h], taken from the
scan's origin O, proves the truncated cone {|q - O| < d, bearing in [a - h, a + h]}
free (the sensor reports the nearest return over its whole width: a lidar bridge's
per-sector minimum, a rangefinder's cone of its field of view). Everything else in the
cone, beyond d, is possibly occupied: the reading's *shadow*
S = {|q - O| >= d, bearing in [a - h, a + h]}. A command is admissible when the
rover's reference point, over the horizon, stays at least B_S from every shadow.
Demanding "out of every shadow" is conservative where sensors overlap (a point one
sensor saw free but another's cone hides is refused); that is the price of a test
that vectorises. Sectors that saw nothing within range are not passed in: their
shadow starts at the sensor's maximum range, which the design tool requires to be
beyond the horizon's reach plus B_S. Directions no sensor covers have no shadow:
covering every direction within reach is an assumption on the sensor layout (a 360
degree lidar meets it; ``smz-rover design`` reports the sensors' widths).

The prediction (the autopilot response model)
---------------------------------------------
From the pose (x0, y0, psi0) with velocity (u0, r0), three phases:

A. the dead time (the pose's age plus the link's round trip, which the service
   measures; T_lag when the caller does not say): the previous command still acts;
B. one guidance period dt: it tracks the candidate command;
C. the backup: brake along the arc it is on at the end of B, the speed target
   ramping down at ATC_DECEL_MAX, the wheels following it with the motor time
   constant tau: the arc length is u_B^2 / (2 a) + u_B tau, exactly, for a first-order
   lag behind a ramp (tau u' = target - u integrates to  int u = int target + tau u_B).

In A and B the velocity follows its target with the first-order lag tau, u and r
together, as the simulator's wheels do (sim.vehicle.SkidSteer: each wheel lags with
the same tau, so (u, r) is a convex combination of start and target). Under that
response the command (0, 0) decays u and r in proportion: the rover brakes along its
current arc, faster than phase C assumes, so phase C is at least as pessimistic as
the simulator. The turn-rate slew ATC_STR_ACC_MAX is not in A and B (the simulator
does not slew today; issue 12 adds the slew to the simulator and its response time to
the design); when the simulator slews, A and B must slew the same way, or the
predicted arcs differ. The prediction clamps the yaw rate to ATC_STR_RAT_MAX as the
autopilot does (the setpoint goes out as requested).

The path is sampled at spacing delta (the largest step between samples of a
candidate's path); a continuous path point is within delta / 2 of a sample, so each
sample is held to B_S + delta / 2 (+ 1 mm for the midpoint-heading integration).

The invariant, and why an admissible command always exists
-----------------------------------------------------------
Assumptions: (1) the world is static; (2) each scan is placed at the pose it was taken
from, and poses are exact (readings' ages then do not matter: a cone proven free stays
free); (3) a sector's distance is the nearest return over its width, with an error
below the ``range_margin_m`` taken off every shadow's start; (4) the autopilot responds
as modelled above: the dead time as given (a longer or shorter one changes where the
new command starts acting, so it must be measured, not bounded), the motor lag tau; (5) the
footprint is covered by B_S (footprint radius <= B_S), so the reference point's
clearance is what matters; (6) the sensors cover every direction within reach.

Claim: if at tick k the issued command was admissible (its trajectory T_k, phases A, B
and C, keeps B_S from the shadows of the readings of tick k), the rover's reference
point stays at least B_S from every obstacle for as long as the filter runs.
Proof by induction. At tick k+1 either some command is admissible against the
readings of tick k+1, and the new trajectory T_{k+1} is certified; or none is, and
the filter issues the backup (0, 0): the autopilot then tracks c_k during its dead
time (phase A of tick k+1 = phase B of tick k) and brakes along the arc T_k ends on,
at least as fast as T_k's phase C assumed, so the rover stays on a prefix of T_k. T_k
was certified by readings that, the world being static, are still true. Once
stopped, turning in place does not move the reference point, and the point is on a
certified trajectory: the filter then allows (0, r_requested). So an admissible
command (the request, a slower one, the backup, or a turn in place) always exists.
New readings never make a certified trajectory wrong; they can only change which
command is certified next.

When the clearance is already below B_S + delta / 2 (an assumption failed: noise
beyond the margin, a moving obstacle; or the rover sits in the band the sampling
margin leaves above B_S), a command is admissible if no sample comes nearer than the
rover is: the filter then lets it move on or back out rather than freezing. Between
samples such a path may dip by up to delta / 2 (millimetres at 0.5 m/s), so in that
band the guarantee is B_S less half the sample spacing; the centimetre taken off every
reading for the messages' resolution (``config``) covers it in practice (BARN).

Nearest to the request: the request itself when admissible (the fast path, which
also returns at once when no shadow lies within reach); else the largest admissible
speed on a grid of fractions of the requested speed at the requested yaw rate; if
that is under a quarter of the request, the fastest admissible command at other yaw
rates (up to the law's turn-in-place rate, with |u| + L |r| <= R w_max), nearest the
requested rate; else the backup. Every candidate is within the wheel limits (7) when
the request is: |u| <= the request's at the same r, or |u| + L |r| <= R w_max.

Moving obstacles break assumption (1). Those the tracker (core.tracking) reports as
moving are passed in as ``movers``: the filter keeps B_S from the region each sweeps
within the horizon (a capsule from its centre now to its centre a horizon later, of
its radius plus two velocity standard deviations times the horizon; core.moving), the
horizon being the dead time, the period and the stop from the fastest speed in play
(``AutopilotResponse.stopping_distance``'s time, u / a + tau). Within the tracker's
assumptions (constant velocity, the estimate within two sigmas) an object is inside
its capsule over the whole horizon, so a certified trajectory keeps B_S from it on
every sample; past the horizon the rover is stopped. Where no command is admissible
(an object faster than the rover driving at it: no escape) the rule above for a rover
already inside B_S applies (no sample nearer than the rover is) and the fallback is
the backup, the stop: passive safety, the rover is stopped at contact. Other rovers'
points are zero-width shadows from the current pose (core.fleet), no more.
A caller that has only points (``core.guidance.step`` without
``sectors``: the kinematic loop, unit tests) gets them as zero-width shadows too: rays
prove only the ray free, so assumption (6) is then the caller's to meet.

Cost: the request is checked in plain floats (``predict_one``; numpy's per-call
overhead dominates at 25 points), shadows that no sample can reach are dropped by a
bound before any distance is computed, and the distances are one (points x shadows)
evaluation; only a refused request pays for the numpy grid (``predict``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from smz_rover.core.moving import Swept, distance_to_swept, swept
from smz_rover.core.tracking import Movers

FloatArray = npt.NDArray[np.float64]

_SPEED_GRID = np.array([0.875, 0.75, 0.625, 0.5, 0.375, 0.25, 0.125, 0.0])
_SLOW = 0.25  # below this fraction of the request, other yaw rates are tried too
_ALT_SPEEDS = np.array([1.0, 0.5, 0.25])  # ... at these fractions of the speed
_RATES = 9  # ... over [-turn rate, +turn rate]
_STEPS_A = 4  # midpoint-heading steps over the dead time
_STEPS_B = 4  # ... over the guidance period
_STEPS_C = 16  # samples along the braking arc
_INTEGRATION_M = 1e-3  # bound on the midpoint-heading integration error over A + B
_STOPPED_M_S = 1e-3
_ARC_FRACTIONS = (np.arange(1, _STEPS_C + 1) / _STEPS_C)[None, :]


@dataclass(frozen=True, slots=True)
class AutopilotResponse:
    """The autopilot response model: ArduPilot Rover's AR_AttitudeControl limits.

    Defaults are ArduPilot's (libraries/APM_Control/AR_AttitudeControl.cpp:
    AR_ATTCONTROL_STEER_RATE_MAX 120 deg/s, AR_ATTCONTROL_STEER_ACCEL_MAX 120 deg/s/s,
    AR_ATTCONTROL_THR_ACCEL_MAX 1 m/s/s; ATC_DECEL_MAX 0 means "use ATC_ACCEL_MAX").
    The motor time constant is the wheels' first-order lag (the simulator's
    ``vehicle.motor_time_constant_s``). ``config.Config.autopilot_response`` takes the
    braking limit from the ``autopilot:`` block; the steering fields keep ArduPilot's
    defaults, so the prediction clamps turns at 120 deg/s even where the block lets the
    autopilot turn faster (a known gap: README, "The safety filter").
    """

    steer_rate_max_rad_s: float = math.radians(120.0)  # ATC_STR_RAT_MAX
    steer_accel_max_rad_s2: float = math.radians(120.0)  # ATC_STR_ACC_MAX
    accel_max_m_s2: float = 1.0  # ATC_ACCEL_MAX
    decel_max_m_s2: float = 1.0  # ATC_DECEL_MAX
    motor_time_constant_s: float = 0.05

    def stopping_distance(self, u: float) -> float:
        """Phase C's arc length from speed u: ramp at the decel limit behind the lag."""
        u = max(u, 0.0)
        return u * u / (2.0 * self.decel_max_m_s2) + u * self.motor_time_constant_s


@dataclass(frozen=True, slots=True)
class Shadows:
    """Possibly occupied regions, planar world frame: one annular sector per reading.

    ``ox, oy``: the scan's origin; ``lo_c, lo_s`` / ``hi_c, hi_s``: unit vectors of the
    sector's clockwise and counter-clockwise edges; ``start``: the reading's distance.
    """

    ox: FloatArray
    oy: FloatArray
    lo_c: FloatArray
    lo_s: FloatArray
    hi_c: FloatArray
    hi_s: FloatArray
    start: FloatArray

    @property
    def size(self) -> int:
        return int(self.start.shape[0])

    def take(self, keep: npt.NDArray[np.bool_]) -> Shadows:
        return Shadows(
            self.ox[keep],
            self.oy[keep],
            self.lo_c[keep],
            self.lo_s[keep],
            self.hi_c[keep],
            self.hi_s[keep],
            self.start[keep],
        )


def shadows(
    ox: FloatArray,
    oy: FloatArray,
    bearing: FloatArray,
    half_width: FloatArray,
    distance: FloatArray,
    range_margin_m: float = 0.0,
) -> Shadows:
    """Shadows of sector readings: absolute bearing (planar, CCW) of each sector's
    centre, its half width (< pi/2), its distance (less ``range_margin_m``)."""
    half = np.clip(half_width, 0.0, 0.5 * math.pi - 1e-6)
    lo, hi = bearing - half, bearing + half
    return Shadows(
        np.asarray(ox, dtype=np.float64),
        np.asarray(oy, dtype=np.float64),
        np.cos(lo),
        np.sin(lo),
        np.cos(hi),
        np.sin(hi),
        np.maximum(np.asarray(distance, dtype=np.float64) - range_margin_m, 0.0),
    )


def concat_shadows(a: Shadows, b: Shadows) -> Shadows:
    return Shadows(
        np.concatenate([a.ox, b.ox]),
        np.concatenate([a.oy, b.oy]),
        np.concatenate([a.lo_c, b.lo_c]),
        np.concatenate([a.lo_s, b.lo_s]),
        np.concatenate([a.hi_c, b.hi_c]),
        np.concatenate([a.hi_s, b.hi_s]),
        np.concatenate([a.start, b.start]),
    )


def no_shadows() -> Shadows:
    e = np.zeros(0)
    return Shadows(e, e, e, e, e, e, e)


def point_shadows(x: float, y: float, bearings: FloatArray, distances: FloatArray) -> Shadows:
    """Readings known only as points (relative bearing and distance from (x, y) with
    heading folded in by the caller): zero-width shadows from (x, y)."""
    n = distances.shape[0]
    return shadows(np.full(n, x), np.full(n, y), bearings, np.zeros(n), distances)


def distance_to_shadows(px: FloatArray, py: FloatArray, sh: Shadows) -> FloatArray:
    """Distance from each point (n,) to each shadow (s,): an (n, s) array.

    Inside the sector's bearings the nearest shadow point is on the arc (d - rho);
    outside, it is on one of the two edge rays (from the arc's corner outwards). Each
    point is expressed in the frame of each edge (a complex product): real part along
    the edge, imaginary part across it (positive: counter-clockwise of it).
    """
    rel = (px + 1j * py)[:, None] - (sh.ox + 1j * sh.oy)[None, :]
    lo = rel * (sh.lo_c - 1j * sh.lo_s)
    hi = rel * (sh.hi_c - 1j * sh.hi_s)
    start = sh.start
    edge_lo = np.where(lo.real >= start, np.abs(lo.imag), np.abs(lo - start))
    edge_hi = np.where(hi.real >= start, np.abs(hi.imag), np.abs(hi - start))
    within = (lo.imag >= 0.0) & (hi.imag <= 0.0)
    inside = np.maximum(start - np.abs(rel), 0.0)
    result: FloatArray = np.where(within, inside, np.minimum(edge_lo, edge_hi))
    return result


@dataclass(frozen=True, slots=True)
class SafetyState:
    """The last command the filter issued (what the autopilot tracks until the next)."""

    u: float = 0.0
    r: float = 0.0


@dataclass(frozen=True, slots=True)
class Filtered:
    u: float
    r: float
    changed: bool  # the request was not admissible
    certified: bool  # False: no candidate was, the backup (or a turn in place) went out
    clearance_m: float  # predicted minimum clearance of the issued trajectory (inf: none near)


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Sampled predicted paths of K candidates: (K, n) points and each one's margin."""

    x: FloatArray
    y: FloatArray
    margin: FloatArray  # half the largest sample spacing + the integration bound
    length: FloatArray


@functools.lru_cache(maxsize=32)
def _lag_weights(
    duration: float, steps: int, tau: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, tuple[float, float]]:
    """Per-step quantities of a first-order lag from v0 to a constant target v_t over
    ``duration`` in ``steps`` steps: int v over step i = v_t h + (v0 - v_t) w_i, the
    heading at the step's middle = psi0 + r_t m_i + (r0 - r_t) c_i; e = exp(-T / tau)."""
    h = duration / steps
    t0: FloatArray = np.arange(steps, dtype=np.float64) * h
    mid: FloatArray = t0 + 0.5 * h
    w: FloatArray
    c: FloatArray
    if tau > 0.0:
        w = tau * (np.exp(-t0 / tau) - np.exp(-(t0 + h) / tau))
        c = tau * (1.0 - np.exp(-mid / tau))
        e = math.exp(-duration / tau)
    else:
        w = np.zeros(steps)
        c = np.zeros(steps)
        e = 0.0
    return np.full(steps, h), w, mid, c, (e, tau * (1.0 - e))


def predict(
    x0: float,
    y0: float,
    psi0: float,
    u0: float,
    r0: float,
    previous: SafetyState,
    u: FloatArray,
    r: FloatArray,
    lag_s: float,
    dt: float,
    response: AutopilotResponse,
) -> Trajectory:
    """Phases A, B, C for K candidate commands (u, r): sampled paths and margins.

    Within A and B the velocity is the lag's closed form and the position advances
    along the heading at each step's middle (second order; bounded by 1 mm here)."""
    tau = response.motor_time_constant_s
    # A (common to every candidate): the previous command through the lag.
    ha, wa, ma, ca, ea = _lag_weights(lag_s, _STEPS_A, tau)
    ua_t, ra_t = previous.u, previous.r
    sa = ua_t * ha + (u0 - ua_t) * wa
    pa = psi0 + ra_t * ma + (r0 - ra_t) * ca
    ax = x0 + np.cumsum(sa * np.cos(pa))
    ay = y0 + np.cumsum(sa * np.sin(pa))
    e, g = ea
    u_a = ua_t + (u0 - ua_t) * e
    r_a = ra_t + (r0 - ra_t) * e
    psi_a = psi0 + ra_t * lag_s + (r0 - ra_t) * g
    # B: each candidate through the lag, from the end of A.  Shapes (K, steps).
    hb, wb, mb, cb, eb = _lag_weights(dt, _STEPS_B, tau)
    uk, rk = u[:, None], r[:, None]
    sb = uk * hb + (u_a - uk) * wb
    pb = psi_a + rk * mb + (r_a - rk) * cb
    bx = float(ax[-1]) + np.cumsum(sb * np.cos(pb), axis=1)
    by = float(ay[-1]) + np.cumsum(sb * np.sin(pb), axis=1)
    e, g = eb
    u_b = np.maximum(u + (u_a - u) * e, 0.0)
    r_b = r + (r_a - r) * e
    psi_b = psi_a + r * dt + (r_a - r) * g
    # C: brake along the arc of curvature r_B / u_B.
    stop = u_b * u_b / (2.0 * response.decel_max_m_s2) + u_b * tau
    moving = u_b > _STOPPED_M_S
    kappa = np.where(moving, r_b / np.where(moving, u_b, 1.0), 0.0)
    s = stop[:, None] * _ARC_FRACTIONS
    ang = kappa[:, None] * s
    # The arc from B at heading psi_B: a chord of s sinc(ang / 2) along psi_B + ang / 2.
    chord = s * np.sinc(ang * (0.5 / math.pi))
    head = psi_b[:, None] + 0.5 * ang
    cx = bx[:, -1:] + chord * np.cos(head)
    cy = by[:, -1:] + chord * np.sin(head)
    k = u.shape[0]
    px = np.concatenate([np.broadcast_to(ax, (k, _STEPS_A)), bx, cx], axis=1)
    py = np.concatenate([np.broadcast_to(ay, (k, _STEPS_A)), by, cy], axis=1)
    step_a = float(np.abs(sa).max())
    step_b = np.abs(sb).max(axis=1)
    spacing = np.maximum(np.maximum(step_a, step_b), stop / _STEPS_C)
    length = float(np.abs(sa).sum()) + np.abs(sb).sum(axis=1) + stop
    return Trajectory(px, py, 0.5 * spacing + _INTEGRATION_M, length)


def predict_one(
    x0: float,
    y0: float,
    psi0: float,
    u0: float,
    r0: float,
    previous: SafetyState,
    u: float,
    r: float,
    lag_s: float,
    dt: float,
    response: AutopilotResponse,
) -> tuple[list[float], list[float], float]:
    """``predict`` for one command in plain floats (numpy's per-call cost dominates at
    this size): the sample points and the margin. The same phases and formulas."""
    tau = response.motor_time_constant_s
    xs: list[float] = []
    ys: list[float] = []
    x, y, psi, uu, rr = x0, y0, psi0, u0, r0
    spacing = 0.0
    for span, steps, (ut, rt) in (
        (lag_s, _STEPS_A, (previous.u, previous.r)),
        (dt, _STEPS_B, (u, r)),
    ):
        h = span / steps
        du, dr = uu - ut, rr - rt
        for i in range(steps):
            t0 = i * h
            if tau > 0.0:
                w = tau * (math.exp(-t0 / tau) - math.exp(-(t0 + h) / tau))
                c = tau * (1.0 - math.exp(-(t0 + 0.5 * h) / tau))
            else:
                w = c = 0.0
            ds = ut * h + du * w
            mid = psi + rt * (t0 + 0.5 * h) + dr * c
            x += ds * math.cos(mid)
            y += ds * math.sin(mid)
            xs.append(x)
            ys.append(y)
            spacing = max(spacing, abs(ds))
        e = math.exp(-span / tau) if tau > 0.0 else 0.0
        psi += rt * span + dr * tau * (1.0 - e)
        uu, rr = ut + du * e, rt + dr * e
    ub = max(uu, 0.0)
    stop = ub * ub / (2.0 * response.decel_max_m_s2) + ub * tau
    kappa = rr / ub if ub > _STOPPED_M_S else 0.0
    for j in range(1, _STEPS_C + 1):
        sj = stop * j / _STEPS_C
        ang = kappa * sj
        half = 0.5 * ang
        chord = sj * (math.sin(half) / half if abs(half) > 1e-9 else 1.0)
        xs.append(x + chord * math.cos(psi + half))
        ys.append(y + chord * math.sin(psi + half))
    spacing = max(spacing, stop / _STEPS_C)
    return xs, ys, 0.5 * spacing + _INTEGRATION_M


def _away_from_nearest(x0: float, y0: float, psi0: float, sh: Shadows) -> float:
    """+1 (turn left) or -1 (right): away from the nearest shadow's corner; 0 if it is
    straight behind or ahead."""
    d = distance_to_shadows(np.array([x0]), np.array([y0]), sh)[0]
    k = int(np.argmin(d))
    mid_c, mid_s = sh.lo_c[k] + sh.hi_c[k], sh.lo_s[k] + sh.hi_s[k]
    norm = math.hypot(mid_c, mid_s) or 1.0
    px = sh.ox[k] + sh.start[k] * mid_c / norm - x0
    py = sh.oy[k] + sh.start[k] * mid_s / norm - y0
    side = math.sin(math.atan2(py, px) - psi0)
    if abs(side) < 1e-3:
        return 0.0
    return -1.0 if side > 0.0 else 1.0


def _clearance(px: FloatArray, py: FloatArray, sh: Shadows, sw: Swept | None) -> FloatArray:
    """Each point's distance to the nearest shadow and, apart, to the nearest swept
    capsule: (2, n) (inf: none). Kept apart so that a rover inside a capsule (allowed
    not to come nearer it) is still held to B_S from the static shadows."""
    d: FloatArray = np.full((2, px.shape[0]), math.inf)
    if sh.size:
        d[0] = distance_to_shadows(px, py, sh).min(axis=1)
    if sw is not None and sw.size:
        d[1] = distance_to_swept(px, py, sw).min(axis=1)
    return d


def _min_clearance(traj: Trajectory, sh: Shadows, sw: Swept | None = None) -> FloatArray:
    """Each candidate's smallest sample distance to the shadows, and to the capsules:
    (2, K)."""
    k, n = traj.x.shape
    d = _clearance(traj.x.ravel(), traj.y.ravel(), sh, sw)
    out: FloatArray = d.reshape(2, k, n).min(axis=2)
    return out


def _admissible(clear: FloatArray, need: FloatArray | float, here: FloatArray) -> FloatArray:
    """Per candidate (columns of the (2, K) clearances): each set's clearance at least
    ``need`` (B_S + the sampling margin), or no nearer than the rover is to that set."""
    ok: FloatArray = (clear[0] >= np.minimum(need, here[0])) & (
        clear[1] >= np.minimum(need, here[1])
    )
    return ok


def filter_command(
    u_req: float,
    r_req: float,
    pose: tuple[float, float, float],
    velocity: tuple[float, float],
    state: SafetyState,
    sh: Shadows,
    safety_margin_m: float,
    lag_s: float,
    dt: float,
    response: AutopilotResponse,
    turn: tuple[float, float, float] | None = None,
    movers: Movers | None = None,
) -> tuple[SafetyState, Filtered]:
    """The admissible command nearest to (u_req, r_req): see the module docstring.

    ``movers``: tracked moving objects (core.tracking); the filter keeps B_S from the
    region each sweeps within the horizon (core.moving, "Moving obstacles" above).

    ``turn`` = (largest yaw rate to try, R w_max, L): when the requested yaw rate is
    blocked, other rates within it (and the wheel limit) are tried; None: not.

    ``pose`` (x, y, psi) and ``velocity`` (u, r) are the rover's, planar frame;
    ``state`` is what this filter issued last; ``sh`` the shadows of the readings.
    """
    x0, y0, psi0 = pose
    u0, r0 = max(velocity[0], 0.0), velocity[1]
    u_req = max(u_req, 0.0)
    v = max(u0, state.u, u_req)
    reach = v * (lag_s + dt) + response.stopping_distance(v) + 0.05
    sw: Swept | None = None
    if movers is not None and movers.size:
        # The horizon: the dead time, the period, and stopping from the fastest speed.
        horizon = lag_s + dt + v / response.decel_max_m_s2 + response.motor_time_constant_s
        sw = swept(movers, horizon)
        gap = distance_to_swept(np.array([x0]), np.array([y0]), sw)[0]
        close = gap < reach + safety_margin_m
        sw = Swept(sw.ax[close], sw.ay[close], sw.bx[close], sw.by[close], sw.radius[close])
        if not sw.size:
            sw = None
    if sh.size or sw is not None:
        # Shadows no sample can come near: |q - O| >= start for q in S, so a point
        # within ``reach`` of (x0, y0) is at least start - |O - P0| - reach from S.
        lower = sh.start - np.hypot(sh.ox - x0, sh.oy - y0)
        near = lower < reach + safety_margin_m
        if near.any() or sw is not None:
            return _filter_near(
                u_req,
                r_req,
                x0,
                y0,
                psi0,
                u0,
                r0,
                state,
                sh.take(near),
                safety_margin_m,
                lag_s,
                dt,
                response,
                turn,
                sw,
            )
    rate_max = response.steer_rate_max_rad_s
    tracked = min(max(r_req, -rate_max), rate_max)
    return SafetyState(u_req, tracked), Filtered(u_req, r_req, False, True, math.inf)


def _filter_near(
    u_req: float,
    r_req: float,
    x0: float,
    y0: float,
    psi0: float,
    u0: float,
    r0: float,
    state: SafetyState,
    sh: Shadows,
    safety_margin_m: float,
    lag_s: float,
    dt: float,
    response: AutopilotResponse,
    turn: tuple[float, float, float] | None,
    sw: Swept | None = None,
) -> tuple[SafetyState, Filtered]:
    # Predicted at the rate the autopilot will turn (ATC_STR_RAT_MAX clamps it); sent
    # as requested, so that a safe request goes out unchanged.
    rate_max = response.steer_rate_max_rad_s
    r_sent = r_req
    r_req = min(max(r_req, -rate_max), rate_max)
    px, py, margin = predict_one(x0, y0, psi0, u0, r0, state, u_req, r_req, lag_s, dt, response)
    # One distance evaluation for the rover's point now and the request's path.
    d = _clearance(np.array([x0, *px]), np.array([y0, *py]), sh, sw)
    here2 = d[:, 0]
    here = float(here2.min())
    req2 = d[:, 1:].min(axis=1, keepdims=True)
    clear_req = float(req2.min())
    if _admissible(req2, safety_margin_m + margin, here2)[0]:
        return SafetyState(u_req, r_req), Filtered(u_req, r_sent, False, True, clear_req)
    us = u_req * _SPEED_GRID
    rs = np.full(us.shape[0], r_req)
    traj = predict(x0, y0, psi0, u0, r0, state, us, rs, lag_s, dt, response)
    clear2 = _min_clearance(traj, sh, sw)
    clear = clear2.min(axis=0)
    ok = np.flatnonzero(_admissible(clear2, safety_margin_m + traj.margin, here2))
    best: tuple[float, float, float, float] | None = None  # (u, r tracked, r sent, clear)
    if ok.size:
        i = int(ok[0])  # the grid runs from the fastest down
        best = (float(us[i]), r_req, r_sent, float(clear[i]))
    if turn is not None and u_req > 0.0 and (best is None or best[0] < _SLOW * u_req):
        # Blocked at the requested yaw rate: another rate may still make way (sliding
        # past an edge rather than stalling in front of it). Fastest first, then the
        # rate nearest the request; |u| + L |r| <= R w_max, the mixer's limit.
        rate, wheel_speed, half_track = turn
        rates = np.linspace(-rate, rate, _RATES)
        ua = np.minimum(
            u_req * _ALT_SPEEDS[:, None], wheel_speed - half_track * np.abs(rates)[None, :]
        ).ravel()
        ra = np.broadcast_to(rates[None, :], (_ALT_SPEEDS.shape[0], _RATES)).ravel()
        keep = ua > 0.0
        ua, ra = ua[keep], ra[keep]
        if ua.size:
            alt = predict(x0, y0, psi0, u0, r0, state, ua, ra, lag_s, dt, response)
            alt2 = _min_clearance(alt, sh, sw)
            clear_alt = alt2.min(axis=0)
            good = np.flatnonzero(_admissible(alt2, safety_margin_m + alt.margin, here2))
            if good.size:
                j = int(good[np.lexsort((np.abs(ra[good] - r_req), -ua[good]))[0]])
                if best is None or ua[j] > best[0]:
                    r_alt = float(ra[j])
                    best = (float(ua[j]), r_alt, r_alt, float(clear_alt[j]))
    if turn is not None and best is not None and best[0] == 0.0 and u0 <= _STOPPED_M_S:
        # Stopped, and only a turn in place is left: turn away from the nearest shadow
        # (as the rate the request gave may be none), so that a heading opens up.
        # Admissible: a stopped rover turning in place does not move its reference point.
        away = _away_from_nearest(x0, y0, psi0, sh) if sh.size else 0.0
        if away != 0.0 and abs(best[1]) < 0.5 * turn[0]:
            rate = min(turn[0], turn[1] / turn[2]) * away
            best = (0.0, rate, rate, best[3])
    if best is not None:
        u, r_track, r_out, c = best
        return SafetyState(u, r_track), Filtered(u, r_out, True, True, c)
    # The backup: brake along the current arc, certified by an earlier tick's readings.
    return SafetyState(0.0, 0.0), Filtered(0.0, 0.0, True, False, here)
