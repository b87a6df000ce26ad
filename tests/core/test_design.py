"""The r_S design tool (SPEC 4.5) against the paper's reference figures."""

from __future__ import annotations

import math

import pytest

from smz_rover.core.design import design, intrusion
from smz_rover.core.params import Gains, Limits, Vehicle


def test_paper_table1_reference_figures() -> None:
    report = design(Vehicle(), Gains(), Limits())
    assert report.u_max_m_s == pytest.approx(2.90, abs=0.005)
    assert report.k3_min == pytest.approx(1 + math.pi**2 / 4)
    assert report.k3_max == pytest.approx(0.1 / 0.25 * 10 * math.pi)
    assert report.k3_min < 3.5 < report.k3_max
    # SPEC 4.5: the closed loop intrudes about 0.10 u_d = 0.21 m.
    assert report.y_max_m == pytest.approx(0.21, abs=0.02)
    assert report.y_max_source == "closed_loop"
    assert report.r_s_m == pytest.approx(report.y_max_m + 0.5 + 2.0 * 0.16)
    # The SMZ needs 2 r_S of sight, the safety filter its reach (braking from u_d at
    # 1 m/s/s after T_lag: 0.32 + 2.0 m) plus B_S (issue 15).
    assert report.filter_reach_m == pytest.approx(2.0 * 0.16 + 2.0**2 / 2.0)
    assert report.sensor_range_needed_m == pytest.approx(
        max(2 * report.r_s_m, report.filter_reach_m + 0.5)
    )
    assert report.min_corridor_m == pytest.approx(2 * report.r_s_m)
    # The paper's eq (21) bound is looser than the simulated loop.
    assert report.y_max_paper_m > report.y_max_m


def test_certified_bound_covers_every_incidence() -> None:
    """A finer sweep than the design's own never intrudes beyond the certified Y_max."""
    vehicle, gains, limits = Vehicle(), Gains(), Limits()
    report = design(vehicle, gains, limits)
    for i in range(91):
        inc = math.radians(i)
        assert intrusion(vehicle, gains, limits, report.r_s_m, inc) <= report.y_max_m + 1e-3


def test_paper_source_uses_eq21() -> None:
    report = design(Vehicle(), Gains(), Limits(), "paper")
    assert report.y_max_m == report.y_max_paper_m
    assert report.r_s_m == pytest.approx(report.y_max_paper_m + 0.5 + 0.32)


def test_faster_cruise_needs_a_bigger_zone() -> None:
    slow = design(Vehicle(), Gains(), Limits(cruise_speed_m_s=1.0))
    fast = design(Vehicle(), Gains(), Limits(cruise_speed_m_s=2.5))
    assert slow.y_max_m < fast.y_max_m and slow.r_s_m < fast.r_s_m
