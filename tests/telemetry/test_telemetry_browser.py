"""Headless Chromium (Debian's, driven by PyPI playwright) on the live dashboard.

Needs /usr/bin/chromium (``apt-get install -y chromium``); never ``playwright
install``. The screenshot is kept in the pytest tmp dir and copied to
tests/telemetry/artifacts/ (ignored by git).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

ARTIFACTS = Path(__file__).parent / "artifacts"
WAIT_MS = 20_000


def _field(rover: str, field: str) -> str:
    return f'document.querySelector(\'[data-rover="{rover}"] [data-field="{field}"]\')'


def test_page_shows_rovers_moving_and_avoiding(
    dashboard: Any, spawn_rover: Any, tmp_path: Path, browser_page: Any
) -> None:
    dash, endpoint = dashboard
    spawn_rover("r1", endpoint)
    spawn_rover("r2", endpoint, "--north-offset", "5", "--speed", "1.5")
    page, problems = browser_page
    page.goto(dash.url)

    # Both rovers appear, each drawn; r1's marker then moves east.
    page.wait_for_function(
        "window.smz && ['r1', 'r2'].every(id => smz.rovers[id] && smz.rovers[id].drawnNE)",
        timeout=WAIT_MS,
    )
    east0 = page.evaluate("smz.rovers.r1.drawnNE[1]")
    page.wait_for_function(f"smz.rovers.r1.drawnNE[1] > {east0} + 1.0", timeout=WAIT_MS)

    # Avoiding: the badge says so and the SMZ circle is drawn.
    page.wait_for_function(
        f"{_field('r1', 'avoiding')}.textContent === 'AVOIDING' && smz.rovers.r1.drawnSmz",
        timeout=WAIT_MS,
    )
    page.wait_for_function(
        "[...document.querySelectorAll('#events li')].some(li => li.dataset.kind === 'avoid_on')",
        timeout=WAIT_MS,
    )
    assert page.evaluate("smz.rovers.r1.path.points_ne.length") == 2
    assert page.evaluate("document.getElementById('conn').dataset.state") == "open"
    assert "zenoh alive" in page.evaluate(f"{_field('r1', 'health')}.textContent")

    shot = tmp_path / "dashboard.png"
    page.screenshot(path=str(shot))
    ARTIFACTS.mkdir(exist_ok=True)
    shutil.copy(shot, ARTIFACTS / "dashboard.png")

    # Back on the path after the obstacle.
    page.wait_for_function(
        f"{_field('r1', 'avoiding')}.textContent === 'on path' && smz.rovers.r1.drawnNE[1] > 12",
        timeout=WAIT_MS,
    )
    assert problems == []
