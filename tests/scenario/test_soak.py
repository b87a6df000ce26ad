"""The soak (issue 8): the generator's 2 r_S guarantee, its determinism, the memory
instruments, the verdict, and a short soak through the command line.

The guarantee is checked by sampling, not with the generator's distance functions:
points spaced ``_STEP`` apart on every obstacle's boundary must be at least
2 r_S + margin from every other obstacle (point-to-segment distances from the samples,
point-to-circle distances, matplotlib's point-in-polygon for containment), and the
start and goal that far from everything by the simulator's own ``World.clearance``.
Sampling can only overestimate a distance, so a world that passes the generator's exact check always
passes this one; a violation deeper than ``_STEP`` / 2 cannot pass it.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import logging
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as MplPath

from smz_rover.cli import main
from smz_rover.scenario import soak, soak_pool
from smz_rover.scenario.soak_memory import MEMORY_KEYS
from smz_rover.sim.world import World
from smz_rover.world import geometry
from smz_rover.world.model import Obstacle, load_scenario

_STEP = 0.01  # m between boundary samples


def _boundary(ob: Obstacle) -> np.ndarray:
    """Points on an obstacle's outline (its position at t = 0)."""
    if ob.circle is not None:
        (n, e), r = ob.circle.center, ob.circle.radius
        k = max(8, math.ceil(2 * math.pi * r / _STEP))
        a = np.linspace(0.0, 2.0 * math.pi, k, endpoint=False)
        return np.stack([n + r * np.cos(a), e + r * np.sin(a)], axis=1)
    pts = list(ob.polygon if ob.polygon is not None else ob.wall or [])
    if ob.polygon is not None:
        pts.append(pts[0])
    out = []
    for a, b in itertools.pairwise(pts):
        k = max(2, math.ceil(math.dist(a, b) / _STEP) + 1)
        t = np.linspace(0.0, 1.0, k)[:, None]
        out.append(np.array(a) + t * (np.array(b) - np.array(a)))
    return np.concatenate(out)


def _min_clearance(points: np.ndarray, obstacles: list[Obstacle]) -> float:
    """Smallest distance from the points to the obstacles (at t = 0; 0 inside one)."""
    best = np.full(len(points), np.inf)
    for ob in obstacles:
        if ob.circle is not None:
            d = np.hypot(*(points - np.array(ob.circle.center)).T) - ob.circle.radius
        else:
            pts = np.array(ob.polygon if ob.polygon is not None else ob.wall, dtype=float)
            ends = np.roll(pts, -1, axis=0) if ob.polygon is not None else pts[1:]
            d = geometry.point_segment_distances(points, pts[: len(ends)], ends).min(axis=1)
            if ob.polygon is not None:
                d = np.where(MplPath(pts).contains_points(points), 0.0, d)
        best = np.minimum(best, d)
    return float(max(best.min(), 0.0))


def _narrowest(gen: soak.Generated) -> float:
    """The narrowest gap in a generated world, measured independently (see the module)."""
    sc = gen.scenario
    obs = sc.world.obstacles
    ends = [(sc.start.north, sc.start.east)]
    if not sc.path.closed:
        ends.append(tuple(sc.path.waypoints[-1]))
    gaps = [World(obs).clearance(n, e, 0.0) for n, e in ends]
    for i, ob in enumerate(obs):
        others = [o for j, o in enumerate(obs) if j != i]
        if others:
            gaps.append(_min_clearance(_boundary(ob), others))
        if ob.wall is not None and len(ob.wall) >= 3:
            # Inside one wall: every segment against the ones not next to it (a U's arms).
            segs = list(itertools.pairwise(ob.wall))
            for a in range(len(segs)):
                for b in range(a + 2, len(segs)):
                    seg = Obstacle.model_validate({"wall": list(segs[b])})
                    other = Obstacle.model_validate({"wall": list(segs[a])})
                    gaps.append(_min_clearance(_boundary(seg), [other]))
    return min(gaps)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), index=st.integers(0, 100_000))
def test_generated_worlds_leave_2_r_s_passages(seed: int, index: int) -> None:
    gen = soak.generate(seed, index)
    sc = gen.scenario
    cfg = sc.config()
    r_s = cfg.design_report().r_s_m
    assert gen.r_s_m == pytest.approx(r_s)
    assert gen.required_gap_m == pytest.approx(2.0 * r_s + soak.DEFAULT_MARGIN_M)
    moving = [o for o in sc.world.obstacles if o.velocity != (0.0, 0.0)]
    assert all(o.appear_s == 0.0 for o in sc.world.obstacles)  # nothing pops up
    assert (gen.world == soak.WORLD_DYNAMIC) == bool(moving)
    assert gen.moving == len(moving)
    narrowest = _narrowest(gen)
    assert narrowest >= gen.required_gap_m - 1e-9
    assert gen.min_gap_m >= gen.required_gap_m
    # Both measures agree on what the narrowest gap is (sampling overestimates it a bit).
    assert narrowest <= gen.min_gap_m + _STEP
    # What the service needs to drive at all: sensors that see 2 r_S ahead.
    assert not cfg.sensors.blind_ahead(2.0 * r_s)


def test_the_independent_check_sees_a_narrow_gap() -> None:
    """The check above is not vacuous: two obstacles 5 cm closer than required fail it."""
    gen = soak.generate(11, 0, path_kind="line", dynamic=False)
    required = gen.required_gap_m
    n, e = 1000.0, 1000.0  # far from everything generated
    narrow = [
        {"circle": {"center": [n, e], "radius": 0.5}},
        {"polygon": [[n, e + 0.5 + required - 0.05], [n + 1, e + 2 + required],
                     [n - 1, e + 2 + required]]},
    ]  # fmt: skip
    obstacles = [*gen.scenario.world.obstacles, *(Obstacle.model_validate(o) for o in narrow)]
    world = gen.scenario.world.model_copy(update={"obstacles": obstacles})
    bad = dataclasses.replace(gen, scenario=gen.scenario.model_copy(update={"world": world}))
    assert _narrowest(bad) < required
    # And the generator's own distance says the same.
    shapes = [geometry.shape_of(Obstacle.model_validate(o)) for o in narrow]
    assert geometry.distance(*shapes) == pytest.approx(required - 0.05, abs=1e-9)


def test_same_seed_same_scenarios() -> None:
    a = [soak.generate(42, i) for i in range(6)]
    b = [soak.generate(42, i) for i in range(6)]
    assert [g.scenario for g in a] == [g.scenario for g in b]
    assert [g.yaml_text() for g in a] == [g.yaml_text() for g in b]
    assert len({g.yaml_text() for g in a}) == 6  # and different indexes differ
    assert soak.generate(43, 0).scenario != a[0].scenario
    kinds = {(g.path_kind, g.world) for i in range(40) for g in [soak.generate(42, i)]}
    assert {k for k, _ in kinds} == set(soak.PATH_KINDS)


def test_same_seed_same_scenario_in_another_process() -> None:
    """No dependence on hash randomisation or process state."""
    code = "from smz_rover.scenario import soak; print(soak.generate(42, 3).yaml_text())"
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout == soak.generate(42, 3).yaml_text() + "\n"


def test_written_scenario_loads_back_identical(tmp_path: Path) -> None:
    for i in range(5):
        gen = soak.generate(9, i)
        f = tmp_path / f"{gen.name}.yaml"
        f.write_text(gen.yaml_text(), encoding="utf-8")
        assert load_scenario(f) == gen.scenario


# -- memory instruments and the verdict ------------------------------------------------


def test_memory_sample_sees_an_allocation() -> None:
    before = soak.memory_sample()
    keep = [[i] for i in range(200_000)]  # ~ 20 MB of small objects
    after = soak.memory_sample()
    assert len(keep) == 200_000
    assert after["py_kblocks"] - before["py_kblocks"] > 150  # type: ignore[operator]
    if before["py_mb"] is not None:
        assert after["py_mb"] - before["py_mb"] > 10  # type: ignore[operator]


_PINNED_ARENAS_PROBE = """
import json
from smz_rover.scenario import soak
before = soak.memory_sample()
made = [[i] for i in range(300_000)]  # ~ 30 MB of small objects in fresh arenas
pinned = made[::2000]  # one lasting object per few arenas
del made
after = soak.memory_sample()
still = [[i] for i in range(300_000)]  # a real leak of the same size is kept
leaked = soak.memory_sample()
print(json.dumps({"before": before, "after": after, "leaked": leaked, "pinned": len(pinned),
                  "still": len(still)}))
"""


def test_arenas_pinned_by_a_few_objects_are_not_memory_kept() -> None:
    # What the 2 h one-worker soak saw: objects made mid-run that last (design cache
    # entries) keep pymalloc's 1 MiB arenas of the run's freed objects resident. In a
    # fresh interpreter: in the suite's, earlier tests' freed arenas take the objects
    # and RSS does not grow.
    out = subprocess.run(
        [sys.executable, "-c", _PINNED_ARENAS_PROBE],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    probe = json.loads(out.stdout)
    before, after, leaked = probe["before"], probe["after"], probe["leaked"]
    assert probe["pinned"] == 150 and probe["still"] == 300_000
    assert after["py_free_mb"] - before["py_free_mb"] > 10
    assert after["rss_mb"] - before["rss_mb"] > 10
    # Kept: at most the list's pointer array (8 B an item, from malloc, not pymalloc) and
    # one partly used arena.
    assert after["rss_kept_mb"] - before["rss_kept_mb"] < 300_000 * 8 / 2**20 + 1
    assert "rss_kept_mb" in MEMORY_KEYS and "rss_mb" not in MEMORY_KEYS
    assert leaked["rss_kept_mb"] - after["rss_kept_mb"] > 10


def test_reachable_bytes_grow_with_what_an_object_keeps() -> None:
    class Holder:
        def __init__(self) -> None:
            self.ticks: list[float] = []

    h = Holder()
    empty = soak.reachable_bytes(h)
    h.ticks.extend(float(i) + 0.5 for i in range(10_000))
    assert soak.reachable_bytes(h) - empty >= 10_000 * 24  # a float each
    assert soak.reachable_bytes(h, [h.ticks]) == pytest.approx(empty, abs=200)


def _series(per_h: float, hours: float = 2.0, n: int = 40) -> list[dict[str, Any]]:
    return [
        {"x": 3600.0 * hours * i / (n - 1), "m": 50.0 + per_h * hours * i / (n - 1)}
        for i in range(n)
    ]


def test_slope_and_verdict() -> None:
    flat = soak.fit_series(_series(0.0), "x", 1800.0, ["m"])
    grows = soak.fit_series(_series(2.0), "x", 1800.0, ["m"])
    assert flat["m_per_h"] == pytest.approx(0.0)
    assert grows["m_per_h"] == pytest.approx(2.0)
    assert soak.growth_verdict(flat, ["m"], 900.0) is True
    assert soak.growth_verdict(grows, ["m"], 900.0) is False
    assert soak.growth_verdict(grows, ["m"], 10 * 3600.0) is None  # too short to tell
    # A bounded buffer: grows, then stays full; after the warm-up it is flat.
    bounded = [{"x": s["x"], "m": min(s["m"], 51.0)} for s in _series(5.0)]
    assert soak.growth_verdict(soak.fit_series(bounded, "x", 1800.0, ["m"]), ["m"], 900) is True
    assert soak.combine([True, None]) is None
    assert soak.combine([True, False, None]) is False
    assert soak.combine([True, True]) is True


def _report(**changes: Any) -> dict[str, Any]:
    report: dict[str, Any] = {
        "collisions_2rs": 0,
        "collisions_dynamic": 0,
        "crashes": [],
        "memory": {"flat": True},
        "long_run": {"flat": True, "run": {"outcome": "timeout"}},
    }
    report.update(changes)
    return report


def test_what_fails_a_soak() -> None:
    assert soak.failures(_report()) == []
    assert soak.failures(_report(collisions_dynamic=3)) == []  # no promise there
    assert soak.failures(_report(memory={"flat": None})) == []  # not measured enough
    assert soak.failures(_report(collisions_2rs=1))
    assert soak.failures(_report(below_b_s_2rs=["soak-1-0003"]))  # the certificate broke
    assert soak.failures(_report(crashes=[{"name": "x"}]))
    assert soak.failures(_report(memory={"flat": False}))
    assert soak.failures(_report(long_run={"flat": False, "run": {}}))
    assert soak.failures(_report(long_run={"error": "long run hung"}))


# -- runs and crashes ----------------------------------------------------------------------


def test_a_failing_run_is_a_crash_with_its_scenario(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    async def broken(*_args: Any, **_kwargs: Any) -> Any:
        raise RuntimeError("service exploded")

    monkeypatch.setattr(soak_pool, "run_scenario", broken)
    row = soak.run_one(5, 2, tmp_path)
    assert row["outcome"] == "crash"
    assert "service exploded" in row["error"]
    assert load_scenario(row["scenario_file"]) == soak.generate(5, 2).scenario


def test_an_error_logged_during_a_run_is_a_crash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = soak_pool.run_scenario

    async def noisy(*args: Any, **kwargs: Any) -> Any:
        logging.getLogger("smz_rover.service.test").error("guidance fault")
        return await real(*args, **kwargs)

    monkeypatch.setattr(soak_pool, "run_scenario", noisy)
    gen = soak.generate(5, 1, timeout_s=2.0)
    row = soak.run_one(5, 1, tmp_path, gen=gen)
    assert row["outcome"] == "crash"
    assert row["outcome_run"] in ("reached", "timeout", "stopped", "collision")
    assert "guidance fault" in row["error"]


def test_a_short_run_reports_its_figures(tmp_path: Path) -> None:
    gen = soak.generate(5, 1, timeout_s=3.0)
    row = soak.run_one(5, 1, tmp_path, gen=gen)
    assert row["outcome"] in ("reached", "timeout", "stopped")
    assert row["sim_time_s"] == pytest.approx(3.0, abs=0.2)
    assert row["min_clearance_m"] > row["footprint_m"]


# -- the command line ---------------------------------------------------------------------


def test_short_soak_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "soak"
    args = ["soak", "--minutes", "0.4", "--seed", "3", "--jobs", "2", "--out", str(out)]
    rc = main([*args, "--long-minutes", "0.2", "--quiet"])
    printed = capsys.readouterr().out
    report = json.loads((out / "soak.json").read_text(encoding="utf-8"))
    assert rc == (0 if report["ok"] else 1)
    assert report["collisions_2rs"] == 0 and report["crashes"] == [], report["failures"]
    assert rc == 0
    assert report["sim_minutes"] >= 0.4
    assert report["runs"] >= 1
    assert sum(report["outcomes"].values()) == report["runs"]
    assert sum(w["runs"] for w in report["by_world"].values()) == report["runs"]
    for worker in report["memory"]["workers"]:
        assert worker["rss_mb_start"] > 0
        assert worker["flat"] is None  # a few runs are not enough to call it
    long = report["long_run"]
    assert long["run"]["outcome"] in ("timeout", "stopped")  # a loop never ends
    assert long["run"]["sim_time_s"] == pytest.approx(12.0, abs=0.1)
    assert len(long["samples"]) >= 1 and long["samples"][0]["service_mb"] > 0
    with open(out / "runs.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == report["runs"]
    assert set(soak.RUN_FIELDS) <= set(rows[0])
    for row in rows:
        assert load_scenario(out / "scenarios" / f"{row['name']}.yaml").name == row["name"]
    assert "PASS" in printed and "2 r_S worlds" in printed


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--minutes", "0"], "--minutes = 0: must be a finite number > 0"),
        (["--minutes", "nan"], "--minutes = nan"),
        (["--minutes", "ten"], "--minutes = 'ten': not a number"),
        (["--minutes", "1", "--jobs", "0"], "--jobs = 0: must be >= 1"),
        (["--minutes", "1", "--seed", "1.5"], "--seed = '1.5': not an integer"),
        (["--minutes", "1", "--long-minutes", "0.01"], "--long-minutes = 0.01"),
        (["--minutes", "1", "--margin", "-1"], "--margin = -1"),
    ],
)
def test_user_mistakes_are_one_line(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["soak", *args, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1, err
    assert message in err
    assert not (tmp_path / "o").exists()  # refused before anything ran


def test_out_must_be_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "file"
    f.write_text("x", encoding="utf-8")
    assert main(["soak", "--minutes", "1", "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err
