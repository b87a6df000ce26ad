"""The speed governor: r_S(u) <= clearance along the path at the governed speed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.core.design import SensingResponse, design
from smz_rover.core.governor import (
    SpeedTable,
    default_speeds,
    max_speed_for,
    narrowest_passage,
    r_s_at,
    speed_profile,
    speed_table,
)
from smz_rover.core.params import Gains, Limits, Vehicle

# A table shaped like sitl/barn.yaml's (core.design at these speeds, rounded).
TABLE = SpeedTable(
    speeds_m_s=(0.1, 0.25, 0.5, 1.0, 1.5, 1.9),
    y_max_m=(0.016, 0.037, 0.066, 0.111, 0.145, 0.166),
    r_s_m=(0.391, 0.420, 0.463, 0.536, 0.597, 0.641),
)
CRAWL, CAP, DECEL = 0.1, 1.9, 1.0

clearances = st.lists(st.floats(0.0, 3.0), min_size=1, max_size=60)


@settings(max_examples=200, deadline=None)
@given(c=clearances, extra=st.sampled_from([0.0, 0.05]), step=st.floats(0.01, 0.5))
def test_the_governed_speed_keeps_r_s_within_the_clearance(
    c: list[float], extra: float, step: float
) -> None:
    clear = np.array(c)
    s = step * np.arange(clear.size)
    prof = speed_profile(s, clear, TABLE, CAP, CRAWL, DECEL, extra)
    r = r_s_at(TABLE, prof.speed_m_s, extra)
    fits = clear >= r_s_at(TABLE, CRAWL, extra)
    # Wherever the crawl's r_S fits, the governed speed's does, and is certified.
    assert np.all(r[fits] <= clear[fits] + 1e-9)
    assert np.all(prof.certified[fits])
    assert np.all((prof.speed_m_s >= CRAWL - 1e-12) & (prof.speed_m_s <= CAP + 1e-12))
    # Every speed is reachable by braking at DECEL from the one before it.
    u2 = prof.speed_m_s**2
    assert np.all(u2[:-1] <= u2[1:] + 2.0 * DECEL * np.diff(s) + 1e-9)


@settings(max_examples=200, deadline=None)
@given(c=st.floats(0.0, 3.0), cap=st.floats(0.2, 1.9))
def test_the_speed_is_the_largest_that_fits(c: float, cap: float) -> None:
    u = float(max_speed_for(TABLE, np.array([c]), cap)[0])
    assert 0.0 <= u <= cap
    if u > 0.0:
        assert float(r_s_at(TABLE, u)) <= c + 1e-9
    if u < cap:
        assert float(r_s_at(TABLE, min(u + 1e-3, cap))) > c - 1e-9


def test_open_ground_runs_at_the_cap_and_a_narrow_passage_slowly() -> None:
    s = np.arange(0.0, 20.0, 0.1)
    clear = np.where((s > 10.0) & (s < 11.0), 0.42, 3.0)  # a 0.84 m wide passage at 10 m
    prof = speed_profile(s, clear, TABLE, CAP, CRAWL, DECEL)
    assert prof.now_m_s == pytest.approx(CAP)
    inside = prof.speed_m_s[(s > 10.0) & (s < 11.0)]
    assert np.all(inside <= 0.25 + 1e-9) and np.all(inside >= 0.24)
    # Slowing down starts in time: at 10 m the speed is down, at 8 m it is not yet.
    assert prof.speed_m_s[np.searchsorted(s, 8.0)] > 1.0
    assert prof.speed_m_s[-1] == pytest.approx(CAP)


def test_too_narrow_for_the_crawl_is_crawled_and_not_certified() -> None:
    prof = speed_profile(np.array([0.0, 1.0]), np.array([0.3, 3.0]), TABLE, CAP, CRAWL, DECEL)
    assert prof.speed_m_s[0] == CRAWL
    assert not prof.certified[0]
    assert prof.certified[1]


def test_narrowest_passage_is_twice_r_s_at_the_crawl() -> None:
    assert narrowest_passage(TABLE, 0.1) == pytest.approx(0.782)
    assert narrowest_passage(TABLE, 0.1, extra_lag_s=0.1) == pytest.approx(0.802)


def test_bad_governor_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match=r"crawl_m_s = 2\.0"):
        speed_profile(np.zeros(1), np.ones(1), TABLE, 1.0, 2.0, DECEL)
    with pytest.raises(ValueError, match="increasing"):
        SpeedTable((0.5, 0.5), (0.1, 0.1), (0.4, 0.4))


def test_the_table_is_core_design_at_each_speed() -> None:
    vehicle = Vehicle(0.098, 0.185, 20.4, 0.334)
    gains = Gains()
    limits = Limits(cruise_speed_m_s=0.5, safety_margin_m=0.37, lag_s=0.055)
    sensing = SensingResponse(motor_time_constant_s=0.05, decel_m_s2=1.0, period_s=0.02)
    speeds = default_speeds(1.5, 0.25, 3)
    assert speeds == pytest.approx((0.25, 0.6124, 1.5), abs=1e-4)
    table = speed_table(vehicle, gains, limits, speeds, sensing=sensing)
    for u, r_s, y in zip(table.speeds_m_s, table.r_s_m, table.y_max_m, strict=True):
        at_u = dataclasses.replace(limits, cruise_speed_m_s=u)
        report = design(vehicle, gains, at_u, sensing=sensing)
        assert r_s == report.r_s_m and y == report.y_max_m
    assert list(table.r_s_m) == sorted(table.r_s_m)  # faster, bigger
    assert table.r_s_m[0] > limits.safety_margin_m
