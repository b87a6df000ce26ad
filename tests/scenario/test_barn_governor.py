"""The governor's crawl on BARN (issue 18): where no speed's r_S fits a passage (BARN's
0.75 m gaps: half width 0.375 m, r_S at 0.1 m/s 0.376 m, and the map's clearance is
lower still), the governed speed is the crawl and only the safety filter certifies
the motion. ``sitl/barn-planner.yaml``'s crawl crosses barn-234 (0.75 m gaps only)
faster than the default one, and the filter holds B_S on every physics step at both
speeds, judged from the simulator's truth (``batch.run_one``). Broken on purpose (the
crawl back at the default): both runs are the same and the first assertion fails."""

from __future__ import annotations

from pathlib import Path

from smz_rover.config import load_config
from smz_rover.planner.config import PlannerConfig
from smz_rover.scenario.batch import run_one

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "sitl" / "barn-planner.yaml"
WORLD = Path(__file__).parent / "barn" / "barn-234.yaml"


def test_the_barn_crawl_crosses_the_narrow_gaps_faster_holding_b_s(tmp_path: Path) -> None:
    cfg = load_config(CONFIG)
    default = PlannerConfig().crawl_speed_m_s
    slow = tmp_path / "default-crawl.yaml"
    slow.write_text(f"extends: {CONFIG}\nplanner:\n  crawl_speed_m_s: {default}\n")
    tuned = run_one(str(WORLD), None, config_file=str(CONFIG), plot=False)
    before = run_one(str(WORLD), None, config_file=str(slow), plot=False)
    assert tuned["outcome"] == "reached" and before["outcome"] == "reached", (tuned, before)
    assert tuned["duration_s"] < before["duration_s"], (tuned, before)
    b_s = cfg.guidance.safety_margin_m
    for summary in (tuned, before):
        assert summary["min_clearance_m"] >= b_s, summary
        assert summary["contacts_moving"] == 0 and summary["contacts_stopped"] == 0, summary
