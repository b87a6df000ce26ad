"""The design report as text and JSON (``smz-rover design`` and ``check-config``)."""

from __future__ import annotations

import json
import math

from smz_rover.config import Config
from smz_rover.core.design import (
    GRAVITY_M_S2,
    SECTOR_FACTOR_MAX,
    DesignReport,
    turn_accel_needed,
)
from smz_rover.core.governor import SpeedTable
from smz_rover.service.streams import min_timed_rate


def report_for(cfg: Config) -> DesignReport:
    return cfg.design_report()


def sensor_warnings(cfg: Config, report: DesignReport) -> list[str]:
    """Problems that do not make the config invalid but that an integrator must know."""
    out = []
    if cfg.guidance.safety_margin_m < cfg.vehicle.footprint_radius_m:
        out.append(
            f"guidance.safety_margin_m = {cfg.guidance.safety_margin_m:g} m is below "
            f"vehicle.footprint_radius_m = {cfg.vehicle.footprint_radius_m:g} m: "
            "the clearance B_S would not cover the footprint"
        )
    ceiling = cfg.autopilot.stream_rate_max_hz
    need = min_timed_rate(cfg.service.pose_timeout_s)
    if need > ceiling:
        out.append(
            f"service.pose_timeout_s = {cfg.service.pose_timeout_s:g} s: a pose that survives "
            f"a ground station's stream reset during a transfer needs {need:.1f} Hz, above "
            f"what the autopilot streams ({ceiling:g} Hz): a MAVProxy start-up on the "
            "service's channel may stop the rover for a few ticks (docs/service.md, Streams)"
        )
    if not cfg.guidance.r_s_sensing_terms:
        out.append(
            "guidance.r_s_sensing_terms = false: r_S leaves out the sector and response "
            "terms (they would add "
            f"{cfg.design_report_with_terms().r_s_m - report.r_s_m:.3f} m); the SMZ's "
            "intrusion bound is then not certified, the clearance B_S still is (the "
            "safety filter)"
        )
    if report.sector_factor >= SECTOR_FACTOR_MAX:
        out.append(
            f"sensor sectors {2 * report.sector_half_width_deg:g} deg wide: the SMZ needs "
            f"4 sin(h/2) < {SECTOR_FACTOR_MAX:g} to bound where C_OA is; r_S is capped there "
            "and its intrusion bound is not certified (the clearance B_S still holds: the "
            "safety filter keeps it)"
        )
    blind = cfg.sensors.blind_ahead(report.sensor_range_needed_m)
    if blind:
        out.append(
            f"no sensor sees 2 r_S = {report.sensor_range_needed_m:.3f} m towards "
            f"{', '.join(f'{d:g}' for d in blind)} deg (longest sensor "
            f"{cfg.sensors.max_range_m:g} m): the service will refuse to drive"
        )
    return out


def _turn_g_needed(cfg: Config, report: DesignReport) -> float:
    vehicle = cfg.vehicle.core()
    cap = report.turn_rate_cap_rad_s
    g = turn_accel_needed(vehicle, cap, cfg.autopilot.speed_max_m_s) / GRAVITY_M_S2
    return math.ceil(g * 100.0) / 100.0  # as config.check_autopilot names it


def as_json(cfg: Config, report: DesignReport) -> str:
    data: dict[str, object] = dict(report.as_dict())
    data["sensor_range_configured_m"] = cfg.sensors.max_range_m
    data["warnings"] = sensor_warnings(cfg, report)
    if cfg.planner.enabled:
        data["governor"] = governor_json(cfg)
    return json.dumps(data, indent=2, sort_keys=True)


def as_text(cfg: Config, report: DesignReport) -> str:
    r = report
    ap = cfg.autopilot
    source = (
        "closed-loop simulation onto the SMZ circle"
        if r.y_max_source == "closed_loop"
        else "the paper's eq (21)"
    )
    lines = [
        f"vehicle        R = {cfg.vehicle.wheel_radius_m:g} m, L = {cfg.vehicle.half_track_m:g} m, "
        f"w_max = {cfg.vehicle.wheel_speed_max_rad_s:.4g} rad/s, "
        f"footprint = {cfg.vehicle.footprint_radius_m:g} m",
        f"u_max          {r.u_max_m_s:.3f} m/s   (10): (R w_max - L/4)/(1 + L/4); "
        f"cruise u_d = {r.cruise_speed_m_s:g} m/s",
        f"k3             {r.k3:g} in ({r.k3_min:.3f}, {r.k3_max:.3f})   "
        f"(18): K_2 (1 + pi^2/4) < k3 < (R/L) w_max, K_2 = {r.k2:g}",
        f"Y_max          {r.y_max_m:.3f} m   from {source}",
        f"  closed loop  {r.y_max_closed_loop_m:.3f} m   (worst incidence "
        f"{r.worst_incidence_deg:.0f} deg over [0, 90])",
        f"  paper (21)   {r.y_max_paper_m:.3f} m   (K_2 = {r.k2:g}, theta0 = 90 deg)",
        f"lag            T_lag = {r.lag_s:.3f} s -> u_d T_lag = {r.lag_margin_m:.3f} m",
        f"autopilot      yaw rate executed up to {math.degrees(r.turn_rate_cap_rad_s):.0f} deg/s "
        f"(ATC_STR_RAT_MAX {_limit(ap.turn_rate_max_deg_s, 'deg/s')}, (R/L) w_max "
        f"{math.degrees(cfg.vehicle.core().yaw_rate_max):.0f} deg/s)",
        f"  turn response T_turn = {r.turn_response_s:.3f} s (cap / ATC_STR_ACC_MAX "
        f"{_limit(ap.turn_accel_max_deg_s2, 'deg/s/s')}) -> u_d T_turn = "
        f"{r.turn_response_margin_m:.3f} m",
        f"  turn G limit needs ATC_TURN_MAX_G >= {_turn_g_needed(cfg, r):.2f} g "
        f"(autopilot.turn_max_g {ap.turn_max_g:g}): g x it / max(speed, 1 m/s) "
        "must not cut a turn the law commands",
        f"response       motor tau = {r.motor_time_constant_s:.3f} s -> u_d tau = "
        f"{r.response_margin_m:.3f} m",
        f"sectors        widest half width h = {r.sector_half_width_deg:.2f} deg "
        f"(lidar increment / 2, rangefinder fov / 2) -> 4 sin(h/2) = {r.sector_factor:.4f}, "
        f"r_S 4 sin(h/2) = {r.sector_margin_m:.3f} m",
        f"r_S            {r.r_s_m:.3f} m = (Y_max + B_S ({r.safety_margin_m:g}) + u_d T_lag "
        f"+ u_d T_turn + u_d tau) / (1 - 4 sin(h/2))",
        f"intrusion      bound Y_max + u_d (T_lag + T_turn + tau) = {r.intrusion_bound_m:.3f} m",
        f"filter         horizon {r.filter_horizon_s:.3f} s = T_lag + dt + u_d / a + tau "
        f"(a = ATC_DECEL_MAX {r.decel_m_s2:g} m/s/s); reach {r.filter_reach_m:.3f} m = "
        f"u_d (T_lag + dt) + u_d^2 / 2a + u_d tau",
        f"sensor range   needed {r.sensor_range_needed_m:.3f} m (2 r_S, and the filter's "
        f"reach + B_S), "
        f"configured {cfg.sensors.max_range_m:g} m",
        f"corridor       narrowest passable {r.min_corridor_m:.3f} m (2 r_S)",
    ]
    lines += governor_lines(cfg)
    lines += [f"warning        {w}" for w in sensor_warnings(cfg, report)]
    return "\n".join(lines)


def governor(cfg: Config) -> tuple[SpeedTable, float, float] | None:
    """With the planner on: the governor's r_S(u) table (core.design at each speed), the
    crawl speed and the narrowest passage the SMZ is certified through at it (2 r_S)."""
    if not cfg.planner.enabled:
        return None
    from smz_rover.core.governor import narrowest_passage
    from smz_rover.service.planning import governor_limits, governor_table

    table = governor_table(cfg)
    _, crawl = governor_limits(cfg)
    return table, crawl, narrowest_passage(table, crawl)


def governor_json(cfg: Config) -> dict[str, object] | None:
    g = governor(cfg)
    if g is None:
        return None
    table, crawl, narrowest = g
    return {
        "speeds_m_s": list(table.speeds_m_s),
        "y_max_m": list(table.y_max_m),
        "r_s_m": list(table.r_s_m),
        "crawl_speed_m_s": crawl,
        "narrowest_passage_at_crawl_m": narrowest,
    }


def governor_lines(cfg: Config) -> list[str]:
    g = governor(cfg)
    if g is None:
        return []
    table, crawl, narrowest = g
    rows = zip(table.speeds_m_s, table.y_max_m, table.r_s_m, strict=True)
    text = ", ".join(f"{u:.2f} -> {y:.3f}/{r:.3f}" for u, y, r in rows)
    return [
        f"governor       u m/s -> Y_max/r_S m: {text}",
        f"  crawl        narrowest passage at {crawl:g} m/s: {narrowest:.3f} m (2 r_S)",
    ]


def _limit(value: float, unit: str) -> str:
    return "off" if value == 0.0 else f"{value:g} {unit}"
