"""Choosing r_S (paper 3.3.2, SPEC 4.5): Y_max by closed-loop simulation, and the report.

Y_max is the deepest intrusion into the SMZ circle when the avoidance law of
SPEC 4.3 takes over on the circle, over incidence angles in [0, pi/2]. The paper
reads it off Fig. 4 (eq 21 with K_2); we simulate the configured law and gains
instead, and also report eq (21)'s bound for comparison.

Two things the paper assumes away enter r_S too (issue 15), each by one function:
the sensors' angular resolution (``sector_factor``) and the wheels' response
(``response_margin``); and the safety filter's horizon (``filter_horizon``) sets how
far the sensors must see:

    r_S = (Y_max + B_S + u_d T_lag + u_d tau) / (1 - 4 sin(h / 2))      (``smz_radius``)

T_lag is ``lag``; the service grows r_S and T_lag with the link latency it measures
(``latency_growth``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

from smz_rover.core.admissible import k3_min, u_max
from smz_rover.core.angles import wrap
from smz_rover.core.autopilot import autopilot_terms, cap_turn_rate
from smz_rover.core.law import saturated_law
from smz_rover.core.params import Gains, GuidanceParams, Limits
from smz_rover.core.records import Vehicle

_SIM_DT = 1e-3
_INCIDENCES = 19  # 0, 5, ..., 90 deg


GRAVITY_M_S2 = 9.80665  # ArduPilot's GRAVITY_MSS
TURN_SPEED_MIN_M_S = 1.0  # AR_ATTCONTROL_STEER_SPEED_MIN: the G limit's speed floor


def turn_accel_needed(vehicle: Vehicle, cap: float, speed_max: float) -> float:
    """The lateral acceleration ATC_TURN_MAX_G must allow (m/s^2) so that it never
    cuts a turn rate the law commands.

    AR_AttitudeControl::get_steering_out_rate clamps the turn rate, after the slew and
    ATC_STR_RAT_MAX, to ATC_TURN_MAX_G x g / max(|speed|, 1 m/s). The law's setpoints
    lie within the wheel limit (7), u + L|r| <= R w_max, the yaw-rate cap and
    0 <= u <= speed_max; this is the largest |r| max(u, 1) over that set: at u = 0
    below 1 m/s (r falls with u there), else at u = 1, speed_max, the kink
    u = R w_max - L cap, or the vertex R w_max / 2 of u (R w_max - u) / L.
    """
    rw, lt = vehicle.wheel_radius_m * vehicle.wheel_speed_max_rad_s, vehicle.half_track_m
    u_top = min(speed_max, rw)

    def r_at(u: float) -> float:
        return max(0.0, min(cap, (rw - u) / lt))

    best = r_at(0.0) * TURN_SPEED_MIN_M_S
    for u in (TURN_SPEED_MIN_M_S, u_top, rw - lt * cap, rw / 2.0):
        if TURN_SPEED_MIN_M_S <= u <= u_top:
            best = max(best, r_at(u) * u)
    return best


@dataclass(frozen=True, slots=True)
class SensingResponse:
    """The design inputs beyond the vehicle and gains (zero: the paper's ideal).

    ``sector_half_width_rad``: the widest sensor sector's half width (a lidar's
    increment / 2, a rangefinder's fov / 2). ``motor_time_constant_s``: the wheels'
    first-order lag. ``decel_m_s2``: the autopilot's ATC_DECEL_MAX. ``period_s``: the
    guidance period."""

    sector_half_width_rad: float = 0.0
    motor_time_constant_s: float = 0.0
    decel_m_s2: float = 1.0
    period_s: float = 0.0
    # False: the sector and response terms are reported but left out of r_S (the
    # SMZ's intrusion bound then ignores them; the clearance rests on the filter).
    in_r_s: bool = True


SECTOR_FACTOR_MAX = 0.75  # beyond it (r_S x 4) the sensors are too coarse for the SMZ


def sector_factor(half_width_rad: float) -> float:
    """4 sin(h/2): a sector reading is placed at the sector's centre, but the nearest
    obstacle point may be anywhere across it at that range rho, up to the chord
    2 rho sin(h/2) away. C_OA comes from a reading within 2 r_S (core.guidance), so it
    is off by up to 2 r_S 2 sin(h/2), and r_S (1 - 4 sin(h/2)) must hold the rest.
    Capped at SECTOR_FACTOR_MAX: coarser sensors leave the SMZ's bound uncertified
    (the design tool warns; the clearance B_S still rests on the safety filter)."""
    return min(4.0 * math.sin(0.5 * half_width_rad), SECTOR_FACTOR_MAX)


def response_margin(cruise_m_s: float, motor_time_constant_s: float) -> float:
    """u_d tau: the wheels follow a new command through a first-order lag tau, so the
    rover runs on about tau longer than T_lag before the command acts."""
    return cruise_m_s * motor_time_constant_s


def filter_horizon(
    cruise_m_s: float, lag_s: float, period_s: float, decel_m_s2: float, tau_s: float
) -> tuple[float, float]:
    """The safety filter's horizon at cruise speed (core.safety): (seconds, metres).

    Dead time T_lag, one guidance period, then braking at ATC_DECEL_MAX behind the
    wheels' lag: u_d (T_lag + dt) + u_d^2 / (2 a) + u_d tau along the arc."""
    seconds = lag_s + period_s + cruise_m_s / decel_m_s2 + tau_s
    reach = (
        cruise_m_s * (lag_s + period_s)
        + cruise_m_s * cruise_m_s / (2.0 * decel_m_s2)
        + cruise_m_s * tau_s
    )
    return seconds, reach


def lag(sensor_period_s: float, control_period_s: float, link_latency_s: float) -> float:
    """T_lag = sensor period + control period + link latency (SPEC 4.5)."""
    return sensor_period_s + control_period_s + link_latency_s


def smz_radius(
    y_max_m: float, safety_margin_m: float, lag_margin_m: float, response_m: float, factor: float
) -> float:
    """r_S = (Y_max + B_S + u_d (T_lag + T_turn) + u_d tau) / (1 - 4 sin(h/2)) (SPEC 4.5,
    with the turn response, the wheels' lag and the sector width of issue 15)."""
    return (y_max_m + safety_margin_m + lag_margin_m + response_m) / (1.0 - factor)


LATENCY_STEPS_PER_S = 100.0  # the latency excess counts in 10 ms steps: no chatter


def latency_growth(
    r_s_m: float, lag_s: float, cruise_m_s: float, latency_s: float, budget_s: float
) -> tuple[float, float]:
    """(r_S, T_lag) for a measured link latency over the ``budget_s`` the design's T_lag
    counts. More latency is more distance driven on old data: both grow by the excess,
    rounded up to 10 ms, r_S by u_d x the excess, so the clearance certificate holds
    for the link there is."""
    excess = math.ceil(max(latency_s - budget_s, 0.0) * LATENCY_STEPS_PER_S) / LATENCY_STEPS_PER_S
    return r_s_m + cruise_m_s * excess, lag_s + excess


@dataclass(frozen=True, slots=True)
class DesignReport:
    u_max_m_s: float
    k2: float
    k3: float
    k3_min: float
    k3_max: float
    y_max_m: float  # the one r_S uses
    y_max_source: str  # "closed_loop" or "paper"
    y_max_closed_loop_m: float
    y_max_paper_m: float  # eq (21) with K_2, worst incidence
    worst_incidence_deg: float
    safety_margin_m: float
    lag_s: float
    lag_margin_m: float  # u_d T_lag
    turn_rate_cap_rad_s: float  # the autopilot executes the law's yaw rate up to this
    turn_response_s: float  # the autopilot's turn-rate slew as a lag
    turn_response_margin_m: float  # u_d x turn_response_s
    intrusion_bound_m: float  # Y_max + u_d (T_lag + T_turn + tau): the sampled-time certificate
    sector_half_width_deg: float
    sector_factor: float  # 4 sin(h/2)
    sector_margin_m: float  # r_S 4 sin(h/2)
    motor_time_constant_s: float
    response_margin_m: float  # u_d tau
    filter_horizon_s: float
    filter_reach_m: float
    decel_m_s2: float
    r_s_m: float
    sensor_range_needed_m: float
    min_corridor_m: float
    cruise_speed_m_s: float

    def as_dict(self) -> dict[str, float | str]:
        return asdict(self)


def intrusion(
    vehicle: Vehicle, gains: Gains, limits: Limits, r_s: float, incidence: float
) -> float:
    """Deepest intrusion into a circle of radius r_s, entered at ``incidence`` rad.

    The robot starts on the circle (y1 = 0) heading ``incidence`` inwards from the
    tangent, with the obstacle kept on its left (side +1); the law runs with the
    SMZ target (s1 = 0, c = 1/r_S) in continuous time (fine Euler steps).
    """
    u_d = limits.cruise_speed_m_s
    # Centre at the origin, robot at (r_s, 0): the CCW tangent is +y (psi = pi/2).
    x, y = r_s, 0.0
    psi = 0.5 * math.pi + incidence
    c = 1.0 / r_s
    deepest = 0.0
    cap = autopilot_terms(vehicle, limits.autopilot).turn_rate_cap_rad_s
    horizon = 4.0 * math.pi * r_s / max(u_d, 1e-6) + 2.0
    steps = int(horizon / _SIM_DT)
    for _ in range(steps):
        dist = math.hypot(x, y)
        phi = math.atan2(-y, -x)  # direction robot -> centre
        y1 = r_s - dist
        deepest = max(deepest, y1)
        theta = wrap(psi - (phi - 0.5 * math.pi))
        out = saturated_law(0.0, y1, theta, c, u_d, vehicle, gains)
        if y1 < -0.05 * r_s or (y1 < deepest * 0.5 and abs(wrap(theta - out.delta)) < 1e-3):
            break  # left the circle, or converged back onto it after the deepest point
        u, r, _ = cap_turn_rate(out.u, out.r, cap)  # what the autopilot executes
        x += u * math.cos(psi) * _SIM_DT
        y += u * math.sin(psi) * _SIM_DT
        psi += r * _SIM_DT
    return deepest


def paper_bound(gains: Gains, u_d: float) -> float:
    """Eq (21) solved numerically at the worst incidence pi/2 (paper Fig. 4's method),
    at the cruise speed u_d."""
    k2, kd = gains.k2, gains.k_delta
    y1, deepest, t = 0.0, 0.0, 0.0
    dt = 1e-4
    th0 = 0.5 * math.pi
    while t < 20.0 / k2:
        a = th0 * math.exp(-k2 * t)
        y1 += dt * u_d / math.sqrt(1.0 + (kd * y1) ** 2) * (math.sin(a) - math.cos(a) * kd * y1)
        deepest = max(deepest, y1)
        t += dt
        if a < 1e-4 and y1 < deepest:
            break
    return deepest


@functools.lru_cache(maxsize=64)
def design(
    vehicle: Vehicle,
    gains: Gains,
    limits: Limits,
    y_max_source: str = "closed_loop",
    sensing: SensingResponse = SensingResponse(),
) -> DesignReport:
    """r_S = (Y_max + B_S + u_d (T_lag + T_turn) + u_d tau) / (1 - 4 sin(h/2)), with Y_max
    at the r_S it produces (a fixed point) under the autopilot's yaw-rate cap, T_turn its
    turn response."""
    u_d, b_s = limits.cruise_speed_m_s, limits.safety_margin_m
    terms = autopilot_terms(vehicle, limits.autopilot)
    turn_margin = u_d * terms.turn_response_s
    lag_margin = u_d * limits.lag_s + turn_margin
    resp = response_margin(u_d, sensing.motor_time_constant_s) if sensing.in_r_s else 0.0
    factor = sector_factor(sensing.sector_half_width_rad) if sensing.in_r_s else 0.0
    y_paper = paper_bound(gains, u_d)
    radius = smz_radius(y_paper, b_s, lag_margin, resp, factor)
    y_loop, worst = 0.0, 0.0
    for _ in range(8):  # the circle's curvature 1/r_S feeds back into the intrusion
        y_loop, worst = 0.0, 0.0
        for i in range(_INCIDENCES):
            inc = 0.5 * math.pi * i / (_INCIDENCES - 1)
            y = intrusion(vehicle, gains, limits, radius, inc)
            if y > y_loop:
                y_loop, worst = y, inc
        y_used = y_loop if y_max_source == "closed_loop" else y_paper
        new_r_s = smz_radius(y_used, b_s, lag_margin, resp, factor)
        converged = abs(new_r_s - radius) < 1e-4
        radius = new_r_s
        if converged or y_max_source != "closed_loop":
            break
    y_used = y_loop if y_max_source == "closed_loop" else y_paper
    horizon_s, reach = filter_horizon(
        u_d, limits.lag_s, sensing.period_s, sensing.decel_m_s2, sensing.motor_time_constant_s
    )
    return DesignReport(
        u_max_m_s=u_max(vehicle),
        k2=gains.k2,
        k3=gains.k3,
        k3_min=k3_min(gains.k2),
        k3_max=vehicle.yaw_rate_max,
        y_max_m=y_used,
        y_max_source=y_max_source,
        y_max_closed_loop_m=y_loop,
        y_max_paper_m=y_paper,
        worst_incidence_deg=math.degrees(worst),
        safety_margin_m=b_s,
        lag_s=limits.lag_s,
        lag_margin_m=lag_margin - turn_margin,
        turn_rate_cap_rad_s=terms.turn_rate_cap_rad_s,
        turn_response_s=terms.turn_response_s,
        turn_response_margin_m=turn_margin,
        intrusion_bound_m=y_used + lag_margin + resp,
        sector_half_width_deg=math.degrees(sensing.sector_half_width_rad),
        sector_factor=factor,
        sector_margin_m=radius * factor,
        motor_time_constant_s=sensing.motor_time_constant_s,
        response_margin_m=resp,
        filter_horizon_s=horizon_s,
        filter_reach_m=reach,
        decel_m_s2=sensing.decel_m_s2,
        r_s_m=radius,
        sensor_range_needed_m=max(2.0 * radius, reach + b_s),
        min_corridor_m=2.0 * radius,
        cruise_speed_m_s=u_d,
    )


def guidance_params(
    vehicle: Vehicle, gains: Gains, limits: Limits, y_max_source: str = "closed_loop"
) -> GuidanceParams:
    return GuidanceParams(
        vehicle, gains, limits, design(vehicle, gains, limits, y_max_source).r_s_m
    )
