"""The dashboard draws the planner's route and map (issue 18, item 5): headless
Chromium (Debian's, driven by PyPI playwright) on the live dashboard, fed by the real
publisher with a real plan (``Replanner`` on a scan of a wall) over zenoh (loopback,
scouting off). Checked on the page's data model and on the canvas's pixels where a map
cell and the route are drawn. Never ``playwright install``; a missing browser fails."""

from __future__ import annotations

import itertools
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from smz_rover.config import TelemetryConfig
from smz_rover.telemetry.publisher import TelemetryPublisher

ARTIFACTS = Path(__file__).parent / "artifacts"
WAIT_MS = 20_000
ROVER_RGB = (0x1F, 0x77, 0xB4)  # the page's first colour: r1's
MAP_RGB = (0x7D, 0x84, 0x8D)
ROUTE_ALPHA, MAP_ALPHA = 0.9, 0.75  # as the page draws them
WHITE = (255, 255, 255)
PLAN_FIELD = 'document.querySelector(\'[data-rover="r1"] [data-field="plan"]\')'
RGB_TOL = 15  # the dashed mission path under the route: 0.1 x (255 - 0x8a) = 12


def _state(t: float) -> dict[str, Any]:
    return {
        "t": t,
        "north": 0.0,
        "east": 0.0,
        "heading_deg": 90.0,
        "u": 0.0,
        "r": 0.0,
        "w_left": 0.0,
        "w_right": 0.0,
        "w_max": 30.0,
        "mode": "GUIDED",
        "armed": True,
        "engaged": True,
        "avoiding": False,
        "target": "none",
        "target_ne": None,
        "c_oa_ne": None,
        "side": 0,
        "r_s": 0.6,
        "s": 0.0,
        "cross_track_m": 0.0,
        "link": "up",
        "failsafe": None,
    }


def _over_white(rgb: tuple[int, int, int], alpha: float) -> np.ndarray:
    return alpha * np.asarray(rgb, dtype=float) + (1.0 - alpha) * np.asarray(WHITE, dtype=float)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    k = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.hypot(*(p - (a + k * ab))))


def _pixels(page: Any, points_ne: list[tuple[float, float]]) -> list[np.ndarray]:
    """What is seen at each point: its canvas pixel over the page's white (the canvas is
    transparent where nothing is drawn); one read of the canvas for all."""
    rgba = page.evaluate(
        """(points) => {
          const c = document.getElementById('world');
          const img = c.getContext('2d').getImageData(0, 0, c.width, c.height);
          return points.map(([n, e]) => {
            const [x, y] = smz.toPx(n, e);
            const k = 4 * (Math.round(y) * c.width + Math.round(x));
            return Array.from(img.data.slice(k, k + 4));
          });
        }""",
        [list(p) for p in points_ne],
    )
    assert all(len(p) == 4 for p in rgba), "a point off the canvas"
    return [_over_white(tuple(p[:3]), p[3] / 255.0) for p in rgba]


def test_the_page_draws_the_planned_route_and_the_occupied_cells(
    dashboard: Any, wall_plans: Any, tmp_path: Path, browser_page: Any
) -> None:
    dash, endpoint = dashboard
    pub = TelemetryPublisher(TelemetryConfig(enabled=True, rate_hz=20.0, connect=[endpoint]), "r1")
    assert pub.start()
    try:
        pub.publish_path([(0.0, 0.0), (0.0, 4.5)], False)
        page, problems = browser_page
        page.goto(dash.url)
        # States until the page has one: the dashboard's subscription is then
        # known to the publisher, and the one plan message cannot be lost.
        t = 0.0
        deadline = time.monotonic() + WAIT_MS / 1e3
        while not page.evaluate("!!(window.smz && smz.rovers.r1 && smz.rovers.r1.state)"):
            assert time.monotonic() < deadline, "the page never got a state"
            t += 0.05
            pub.offer_state(_state(t))
        (snap,) = wall_plans([t])
        pub.offer_plan(snap)
        route = np.asarray(snap.waypoints_ne)
        cells = snap.occupied_ne
        page.wait_for_function(
            f"smz.rovers.r1.drawnPlan === {route.shape[0]}"
            f" && smz.rovers.r1.drawnCells === {cells.shape[0]}",
            timeout=WAIT_MS,
        )
        # The page holds the published plan and map.
        got = page.evaluate("smz.rovers.r1.plan")
        assert got["status"] == "ok" and got["t"] == snap.made_at
        np.testing.assert_allclose(got["waypoints_ne"], route, atol=5e-4)
        got_map = page.evaluate("smz.rovers.r1.map")
        np.testing.assert_allclose(got_map["cells_ne"], cells, atol=5e-4)
        assert got_map["cell_m"] == snap.occupied_cell_m
        text = page.evaluate(
            'document.querySelector(\'[data-rover="r1"] [data-field="plan"]\').textContent'
        )
        assert text.startswith("plan ok") and f"map {cells.shape[0]} cells" in text

        shot = tmp_path / "dashboard-planner.png"
        page.screenshot(path=str(shot))
        ARTIFACTS.mkdir(exist_ok=True)
        shutil.copy(shot, ARTIFACTS / "dashboard-planner.png")
        # Where they are drawn. A cell far from the route and the mission path:
        segs = list(itertools.pairwise(route))
        far = max(
            cells,
            key=lambda c: min(min(_segment_distance(c, a, b) for a, b in segs), abs(c[0]) + 0.0),
        )
        assert min(_segment_distance(far, a, b) for a, b in segs) > 0.3
        # The route: the middle of its longest leg, away from the rover's marker.
        a, b = max(segs, key=lambda ab: float(np.hypot(*(ab[1] - ab[0]))))
        mid = 0.5 * (a + b)
        assert math.hypot(*mid) > 0.5
        # And open ground beyond the wall, where neither is.
        cell_px, route_px, open_px = _pixels(
            page,
            [(float(far[0]), float(far[1])), (float(mid[0]), float(mid[1])), (-1.35, 3.85)],
        )
        np.testing.assert_allclose(cell_px, _over_white(MAP_RGB, MAP_ALPHA), atol=RGB_TOL)
        np.testing.assert_allclose(route_px, _over_white(ROVER_RGB, ROUTE_ALPHA), atol=RGB_TOL)
        np.testing.assert_allclose(open_px, WHITE, atol=RGB_TOL)
    finally:
        pub.close()
    assert problems == []
