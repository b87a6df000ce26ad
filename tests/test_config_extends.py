"""A config file's ``extends``: the named file (relative to the one naming it) under the
file's own blocks, deep-merged; chains, cycles, a missing or non-mapping file; every
command that takes a config file reads it through the same loader."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from smz_rover.config import ConfigError, load_config, parse_config, read_config_file

ROOT = Path(__file__).resolve().parents[1]

# sitl/barn-planner.yaml written out flat: barn.yaml's blocks with its own on top (its
# B_S and its planner block).
BARN_PLANNER_FLAT = """
vehicle:
  wheel_radius_m: 0.098
  half_track_m: 0.185
  wheel_speed_max_rad_s: 20.4
  footprint_radius_m: 0.334
  motor_time_constant_s: 0.05
guidance:
  rate_hz: 50
  cruise_speed_m_s: 0.5
  k3: 3.5
  k_k: 1.0
  k_delta: 1.0
  k2: 1.0
  safety_margin_m: 0.355
  link_latency_s: 0.01
  hysteresis_deg: 3
  goal_tolerance_m: 0.5
  r_s_sensing_terms: false
sensors:
  lidar:
    sectors: 72
    increment_deg: 5
    min_range_m: 0.05
    max_range_m: 6.0
    rate_hz: 40
autopilot:
  loop_rate_hz: 100.0
planner:
  enabled: true
  replan_hz: 4.0
  crawl_speed_m_s: 0.25
  clearance_margin_m: 0.0
  search_resolution_m: 0.05
  decay_s: 30.0
  preferred_clearance_m: 0.6
  squeeze_clearance_m: 0.25
  unknown_cost: 2.0
  release_wound_smz: true
"""


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_barn_planner_is_barn_with_its_planner_block_as_before() -> None:
    path = ROOT / "sitl" / "barn-planner.yaml"
    assert "extends" in yaml.safe_load(path.read_text())  # it does build on barn.yaml
    flat = yaml.safe_load(BARN_PLANNER_FLAT)
    assert read_config_file(path) == flat
    cfg = load_config(path)
    assert cfg == parse_config(flat)
    assert cfg.model_dump() == parse_config(flat).model_dump()
    assert cfg.planner.enabled and cfg.guidance.safety_margin_m == 0.355


def test_blocks_are_merged_key_by_key_the_own_file_winning(tmp_path: Path) -> None:
    _write(
        tmp_path / "base" / "root.yaml",
        "vehicle_id: base\nguidance: {cruise_speed_m_s: 1.0, k3: 3.0}\n"
        "path: {waypoints: [[0, 0], [0, 5]]}\n",
    )
    # a chain: mid extends root (its own directory's), top extends mid
    _write(tmp_path / "base" / "mid.yaml", "extends: root.yaml\nguidance: {k3: 3.5}\n")
    top = _write(
        tmp_path / "top.yaml",
        "extends: base/mid.yaml\nvehicle_id: top\npath: {waypoints: [[0, 0], [3, 3], [6, 0]]}\n",
    )
    cwd = Path.cwd()
    os.chdir(tmp_path / "base")  # relative to the including file, not to where we are
    try:
        cfg = load_config(top)
    finally:
        os.chdir(cwd)
    assert cfg.vehicle_id == "top"
    assert cfg.guidance.cruise_speed_m_s == 1.0 and cfg.guidance.k3 == 3.5  # merged
    assert [list(p) for p in cfg.path.waypoints] == [[0, 0], [3, 3], [6, 0]]  # a list: replaced


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        ({"a.yaml": "extends: nothere.yaml\n"}, "a.yaml: extends = 'nothere.yaml': no such file"),
        ({"a.yaml": "extends: a.yaml\n"}, "a.yaml: extends = 'a.yaml': a cycle of extends"),
        (
            {"a.yaml": "extends: b.yaml\n", "b.yaml": "extends: a.yaml\n"},
            "a.yaml: extends = 'b.yaml': ",
        ),
        (
            {"a.yaml": "extends: b.yaml\n", "b.yaml": "- 1\n- 2\n"},
            "b.yaml: top level must be a mapping, got list",
        ),
        ({"a.yaml": "extends: 3\n"}, "a.yaml: extends = 3: expected a file name"),
        ({"a.yaml": "extends: [b.yaml]\n"}, "a.yaml: extends = ['b.yaml']: expected a file name"),
        (
            {"a.yaml": "extends: b.yaml\n", "b.yaml": "guidance: {k3: -1}\n"},
            "a.yaml: guidance.k3 = -1",
        ),
    ],
)
def test_bad_extends_is_one_line_naming_it(
    tmp_path: Path, files: dict[str, str], expected: str
) -> None:
    for name, text in files.items():
        _write(tmp_path / name, text)
    with pytest.raises(ConfigError) as err:
        load_config(tmp_path / "a.yaml")
    message = str(err.value)
    assert "\n" not in message
    assert expected in message
    if "b.yaml" in files and "extends: a.yaml" in files["b.yaml"]:
        assert "a cycle of extends" in message


def test_extends_is_only_a_top_level_key(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.yaml", "guidance: {extends: b.yaml}\n")
    with pytest.raises(ConfigError, match=r"guidance\.extends: unknown key"):
        load_config(path)


@pytest.mark.parametrize(
    "argv",
    [
        ["check-config", "{file}"],
        ["design", "--config", "{file}", "--json"],
    ],
)
def test_the_commands_read_an_extending_file(tmp_path: Path, argv: list[str]) -> None:
    """check-config (systemd's ExecStartPre) and design read an extending file."""
    base = _write(tmp_path / "conf" / "base.yaml", (ROOT / "sitl" / "barn.yaml").read_text())
    own = _write(
        tmp_path / "rover.yaml", f"extends: {base.relative_to(tmp_path)}\nvehicle_id: ext\n"
    )
    cmd = [sys.executable, "-m", "smz_rover.cli", *(a.format(file=own) for a in argv)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    expected = load_config(ROOT / "sitl" / "barn.yaml")
    if "--json" in argv:
        body = json.loads(out.stdout)
        assert json.dumps(body).count("0.37") >= 1  # barn's B_S, from the base
    else:
        assert out.stdout.startswith(f"{own}: ok")
    assert load_config(own).guidance == expected.guidance
    # A missing base: exit 2 (a config error), one line naming extends.
    bad = _write(tmp_path / "bad.yaml", "extends: gone.yaml\n")
    cmd = [sys.executable, "-m", "smz_rover.cli", *(a.format(file=bad) for a in argv)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 2
    assert "extends = 'gone.yaml': no such file" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--config", "{file}"],  # systemd's ExecStart
        ["scenario", "run", "{scenario}", "--out", "{out}", "--config", "{file}"],
        ["fleet-router", "--config", "{file}", "--cert", "c.pem", "--key", "k.pem"],
    ],
)
def test_the_other_commands_resolve_extends_too(tmp_path: Path, argv: list[str]) -> None:
    """A missing base is refused by each before anything starts: the same loader."""
    bad = _write(tmp_path / "bad.yaml", "extends: gone.yaml\n")
    scenario = ROOT / "sitl" / "scenarios" / "box.yaml"
    args = [a.format(file=bad, scenario=scenario, out=tmp_path / "out") for a in argv]
    cmd = [sys.executable, "-m", "smz_rover.cli", *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"smz-rover: error: {bad}: extends = 'gone.yaml': no such file ({tmp_path / 'gone.yaml'})"
    ]
