"""Config and scenario errors are one line naming the key, the value and the rule."""

from __future__ import annotations

import contextlib
import io
import math
import random
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.config import Config, ConfigError, load_config, parse_config

ROOT = Path(__file__).resolve().parents[1]

MISTAKES = [
    ({"guidance": {"k3": -1}}, "guidance.k3 = -1"),
    ({"guidance": {"k3": "fast"}}, "guidance.k3 = 'fast'"),
    ({"guidance": {"k3": 20}}, "(10)"),
    ({"guidance": {"k3": 3.0}}, "(18)"),
    ({"guidance": {"cruise_speed_m_s": 5}}, "u_max"),
    ({"vehicel": {}}, "vehicel: unknown key"),
    (
        {"sensors": {"rangefinders": [{"orientation": 9}]}},
        "sensors.rangefinders[0].orientation = 9",
    ),
    ({"sensors": {"rangefinders": [{"max_range_m": 3}]}}, "orientation: required"),
    ({"guidance": {"rate_hz": 80}}, "guidance.rate_hz = 80"),
    ({"mavlink": {"system_id": 0}}, "mavlink.system_id = 0"),
    ({"vehicle_id": "rover one"}, "vehicle_id = 'rover one'"),
    ({"guidance": {"theta_a_deg": float("nan")}}, "guidance.theta_a_deg"),
    ({"service": {"engage": "sometimes"}}, "service.engage = 'sometimes'"),
    ([1, 2], "top level must be a mapping"),
]


@pytest.mark.parametrize(("doc", "expected"), MISTAKES)
def test_mistake_is_one_clear_line(doc: object, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(doc, "rover.yaml")
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("rover.yaml: ")
    assert expected in text


def test_default_yaml_is_the_built_in_defaults() -> None:
    assert load_config(ROOT / "config" / "default.yaml") == Config()


def test_every_example_config_loads() -> None:
    for path in sorted((ROOT / "config").glob("**/*.yaml")):
        load_config(path)


@pytest.mark.parametrize(
    "text",
    ["guidance: {k3: [1, 2]}", "guidance: {k3: 1e999}", "a: [unclosed", "{", "\t- x"],
)
def test_check_config_exit_2_without_traceback(tmp_path: Path, text: str) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    proc = subprocess.run(
        [sys.executable, "-m", "smz_rover", "check-config", str(cfg)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert str(cfg) in proc.stderr


def test_missing_file_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_design_json_has_the_documented_keys() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "smz_rover", "design", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    data = yaml.safe_load(proc.stdout)
    for key in (
        "u_max_m_s",
        "k3_min",
        "k3_max",
        "y_max_m",
        "r_s_m",
        "sensor_range_needed_m",
        "min_corridor_m",
        "sector_margin_m",
        "response_margin_m",
        "filter_horizon_s",
        "filter_reach_m",
    ):
        assert isinstance(data[key], float), key
    # The SMZ needs 2 r_S of sight; the safety filter its reach plus B_S (issue 15).
    needed = max(2 * data["r_s_m"], data["filter_reach_m"] + data["safety_margin_m"])
    assert data["sensor_range_needed_m"] == pytest.approx(needed)
    assert data["r_s_m"] == pytest.approx(
        (data["y_max_m"] + data["safety_margin_m"] + data["lag_margin_m"])
        + data["response_margin_m"]
        + data["sector_margin_m"]
    )
    assert abs(data["u_max_m_s"] - 2.90) < 0.005


def test_design_warns_when_sensors_are_too_short(tmp_path: Path) -> None:
    cfg = tmp_path / "short.yaml"
    cfg.write_text("sensors: {lidar: {max_range_m: 1.5}}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "smz_rover", "design", "--config", str(cfg)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "refuse to drive" in proc.stdout


yaml_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
)
yaml_doc = st.recursive(
    yaml_leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(
            st.one_of(
                st.sampled_from(
                    [
                        "vehicle",
                        "guidance",
                        "sensors",
                        "path",
                        "mavlink",
                        "service",
                        "k3",
                        "lidar",
                        "rangefinders",
                        "waypoints",
                        "endpoint",
                        "rate_hz",
                        "telemetry",
                    ]
                ),
                st.text(max_size=8),
            ),
            inner,
            max_size=5,
        ),
    ),
    max_leaves=25,
)


@settings(max_examples=400, deadline=None)
@given(doc=yaml_doc)
def test_random_documents_are_accepted_or_refused_in_one_line(doc: object) -> None:
    """Whatever the document, the loader returns a config or raises a one-line
    ConfigError: never another exception (which the CLI would show as a traceback)."""
    try:
        parse_config(doc, "fuzz.yaml")
    except ConfigError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=200, deadline=None)
@given(text=st.text(max_size=200))
def test_random_text_files_never_crash_the_loader(
    tmp_path_factory: pytest.TempPathFactory, text: str
) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "c.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        load_config(path)
    except ConfigError as exc:
        assert "\n" not in str(exc)


# -- the same fuzz at the command line: exit code 2 and exactly one line ---------------


def _cli(*argv: str) -> tuple[int, str]:
    """The CLI's main in this process (it returns the exit code), with its stderr."""
    from smz_rover.cli import main

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse's own usage errors
            code = int(exc.code or 0)
    return code, err.getvalue()


def _refused_in_one_line(code: int, err: str) -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("smz-rover: error: "), err
    assert "Traceback" not in err


@settings(max_examples=200, deadline=None)
@given(doc=yaml_doc)
def test_random_documents_at_the_cli_are_valid_or_one_line_exit_2(
    tmp_path_factory: pytest.TempPathFactory, doc: object
) -> None:
    path = tmp_path_factory.mktemp("cli") / "c.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    code, err = _cli("check-config", str(path))
    if code == 0:
        return  # a valid config (e.g. {}): `run` would start the service; not here
    _refused_in_one_line(code, err)
    # `run` refuses the same file the same way, before opening anything.
    _refused_in_one_line(*_cli("run", "--config", str(path)))


@settings(max_examples=150, deadline=None)
@given(raw=st.binary(max_size=200))
def test_random_bytes_at_the_cli_are_one_line_exit_2(
    tmp_path_factory: pytest.TempPathFactory, raw: bytes
) -> None:
    path = tmp_path_factory.mktemp("cli") / "c.yaml"
    path.write_bytes(raw)
    code, err = _cli("check-config", str(path))
    if code != 0:
        _refused_in_one_line(code, err)
        _refused_in_one_line(*_cli("run", "--config", str(path)))


def test_random_documents_in_real_processes_exit_2_in_one_line(tmp_path: Path) -> None:
    """A few real processes, so nothing (logging set-up, imports) differs from a rover."""
    rng = random.Random(1)
    junk = {
        rng.choice(["guidance", "mavlink", "service", "x"]): {
            rng.choice(["k3", "endpoint", "state_dir", "y"]): rng.choice([[1, 2], "\x00", -1e9])
        }
    }
    for name, content in (("doc.yaml", yaml.safe_dump(junk)), ("raw.yaml", rng.randbytes(64))):
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
        for argv in (["check-config", str(path)], ["run", "--config", str(path)]):
            proc = subprocess.run(
                [sys.executable, "-m", "smz_rover", *argv],
                capture_output=True,
                text=True,
                timeout=60,
                check=False,
            )
            _refused_in_one_line(proc.returncode, proc.stderr)


def test_r_s_budgets_sectors_and_wheel_lag_unless_told_not_to() -> None:
    """Issue 15: r_S = (Y_max + B_S + u_d T_lag + u_d tau) / (1 - 4 sin(h/2)); with
    ``guidance.r_s_sensing_terms: false`` the paper's Y_max + B_S + u_d T_lag."""
    full = Config().design_report()
    paper = Config.model_validate({"guidance": {"r_s_sensing_terms": False}}).design_report()
    base = full.y_max_m + full.safety_margin_m + full.lag_margin_m
    assert paper.r_s_m == pytest.approx(paper.y_max_m + 0.5 + paper.lag_margin_m)
    assert full.r_s_m == pytest.approx((base + 2.0 * 0.05) / (1 - 4 * math.sin(math.radians(1.25))))
    assert full.r_s_m > paper.r_s_m
    # The filter's horizon uses the wheel lag either way.
    assert paper.filter_reach_m == full.filter_reach_m
