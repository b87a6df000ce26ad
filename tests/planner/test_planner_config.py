"""The planner: block: defaults, one-line errors naming the field and the value."""

from __future__ import annotations

import pytest

from smz_rover.planner.config import PlannerConfig, PlannerConfigError, check, parse_planner


def test_absent_means_off_with_the_defaults() -> None:
    assert parse_planner(None) == PlannerConfig()
    assert not parse_planner({}).enabled


def test_a_full_block_is_read() -> None:
    cfg = parse_planner(
        {
            "enabled": True,
            "window_m": 10,
            "resolution_m": 0.05,
            "search_resolution_m": 0.15,
            "replan_hz": 4,
            "max_speed_m_s": 1.5,
            "crawl_speed_m_s": 0.2,
        }
    )
    assert cfg.enabled and cfg.window_m == 10.0 and cfg.coarsen == 3 and cfg.cells == 200
    assert cfg.max_speed_m_s == 1.5 and cfg.crawl_speed_m_s == 0.2


@pytest.mark.parametrize(
    ("block", "message"),
    [
        ({"window": 12}, "planner.window = 12: unknown field"),
        ({"enabled": "yes"}, "planner.enabled = 'yes': must be true or false"),
        ({"window_m": -3}, "planner.window_m = -3: must be >= 2.0"),
        ({"resolution_m": "fine"}, "planner.resolution_m = 'fine': must be a number"),
        ({"replan_hz": 0}, "planner.replan_hz = 0: must be > 0.0"),
        ({"decay_s": float("nan")}, "planner.decay_s = nan: must be finite"),
        ({"max_speed_m_s": True}, "planner.max_speed_m_s = True: must be a number"),
        ({"search_resolution_m": 0.07}, "planner.search_resolution_m = 0.07: must be a whole"),
        ({"window_m": 60, "resolution_m": 0.05}, "planner.window_m = 60.0: over 1000 cells"),
        ({"max_speed_m_s": 0.05}, "planner.crawl_speed_m_s = 0.1: must not exceed"),
        ({"squeeze_clearance_m": -0.1}, "planner.squeeze_clearance_m = -0.1: must be >= 0.0"),
        ({"unknown_cost": "high"}, "planner.unknown_cost = 'high': must be a number"),
        ({"unknown_cost": 1000}, "planner.unknown_cost = 1000: must be <= 100.0"),
    ],
)
def test_a_mistake_is_one_line_naming_field_and_value(
    block: dict[str, object], message: str
) -> None:
    with pytest.raises(PlannerConfigError) as err:
        parse_planner(block)
    text = str(err.value)
    assert text.startswith(message)
    assert "\n" not in text


def test_not_a_mapping() -> None:
    with pytest.raises(PlannerConfigError, match=r"^planner = \[1\]: must be a mapping$"):
        parse_planner([1])


def test_cross_checks_against_the_rest_of_the_config() -> None:
    assert check(PlannerConfig(), u_max_m_s=1.87, guidance_hz=50.0, block_m=0.384) == []
    problems = check(
        parse_planner(
            {
                "max_speed_m_s": 3.0,
                "replan_hz": 30,
                "squeeze_clearance_m": 0.4,
                "preferred_clearance_m": 0.3,
            }
        ),
        u_max_m_s=1.87,
        guidance_hz=20.0,
        block_m=0.384,
    )
    assert [p.split(" = ")[0] for p in problems] == [
        "planner.max_speed_m_s",
        "planner.replan_hz",
        "planner.squeeze_clearance_m",
        "planner.preferred_clearance_m",
    ]
    squeezed = parse_planner({"squeeze_clearance_m": None, "unknown_cost": 2})
    assert squeezed.squeeze_clearance_m is None and squeezed.unknown_cost == 2.0
