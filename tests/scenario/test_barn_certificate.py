"""The clearance certificate on BARN: the worlds whose clearance came nearest to B_S in
the 300-world run (BENCHMARKS.md, "BARN (300 worlds)"), run through the batch's own
path (``batch.run_one``, the worker of ``smz-rover scenario batch``) with
``sitl/barn.yaml``, judged from the simulator's truth: the clearance of every 5 ms
physics step stays >= B_S and nothing touches the rover.

The worlds (barn-243 0.3789 m, barn-048 and barn-234 0.3790 m on 2026-12-19) are copies
of the shared benchmark's conversion of BARN (Perille et al. 2020; the-barn-challenge,
MIT licence) in ``tests/scenario/barn/``, with their ``index.json`` rows so that the
batch scores them as BARN worlds. Broken on purpose: the filter keeping B_S - 3 cm
gives barn-048 0.349 m, and the filter passing the request through makes barn-243
collide (0.334 m at 31.3 s): both fail here.

With the planner (``sitl/barn-planner.yaml``, B_S 0.355 m): barn-112 came nearest
(0.362 m) in its 300-world run, and barn-234 is passable only through 0.75 m gaps;
both are reached, B_S held on every step."""

from __future__ import annotations

from pathlib import Path

import pytest

from smz_rover.config import load_config
from smz_rover.scenario.batch import run_one

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "sitl" / "barn.yaml"
PLANNER_CONFIG = ROOT / "sitl" / "barn-planner.yaml"
HERE = Path(__file__).parent / "barn"
PLANNER_WORLDS = [HERE / "barn-112.yaml", HERE / "barn-234.yaml"]
WORLDS = sorted(f for f in HERE.glob("barn-*.yaml") if f.name != "barn-112.yaml")


def test_the_lowest_clearance_worlds_are_here() -> None:
    assert len(WORLDS) >= 2


@pytest.mark.parametrize("file", WORLDS, ids=[f.stem for f in WORLDS])
def test_barn_world_holds_b_s_on_every_physics_step(file: Path) -> None:
    b_s = load_config(str(CONFIG)).guidance.safety_margin_m
    summary = run_one(str(file), None, config_file=str(CONFIG), plot=False)
    assert summary["safety_margin_m"] == b_s, summary
    # min_clearance_m is the simulator's minimum over its physics steps (truth).
    assert summary["min_clearance_m"] >= b_s, summary
    assert summary["outcome"] in ("reached", "timeout", "stopped"), summary
    assert summary["contacts_moving"] == 0 and summary["contacts_stopped"] == 0, summary
    assert summary["barn"] is not None and summary["barn"]["passage_m"] > 0.0, summary


@pytest.mark.parametrize("file", PLANNER_WORLDS, ids=[f.stem for f in PLANNER_WORLDS])
def test_the_planner_reaches_narrow_barn_worlds_holding_b_s(file: Path) -> None:
    b_s = load_config(str(PLANNER_CONFIG)).guidance.safety_margin_m
    summary = run_one(str(file), None, config_file=str(PLANNER_CONFIG), plot=False)
    assert summary["safety_margin_m"] == b_s, summary
    assert summary["min_clearance_m"] >= b_s, summary
    assert summary["outcome"] == "reached", summary
    assert summary["contacts_moving"] == 0 and summary["contacts_stopped"] == 0, summary
