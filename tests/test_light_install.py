"""The service's own install stays light (README: scipy is the `planner` extra): running
the service, its config and the command line never import scipy unless the planner is
on, and turning the planner on without scipy is a one-line config error."""

from __future__ import annotations

import subprocess
import sys

import pytest

from smz_rover import config as config_module
from smz_rover.config import ConfigError, parse_config

PROBE = """
import sys
import smz_rover.app, smz_rover.cli, smz_rover.clicommands, smz_rover.service.daemon
from smz_rover.cli import main
from smz_rover.config import load_config
from smz_rover.service.daemon import Service
cfg = load_config()
Service(cfg)
heavy = sorted(m for m in ("scipy", "matplotlib") if m in sys.modules)
print(" ".join(heavy))
"""


def test_the_service_runs_without_scipy_imported() -> None:
    """(Broken on purpose, service/planning.py importing planner.grid at module level:
    "scipy" is printed and this fails.)"""
    out = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "", out.stdout


def test_the_planner_without_scipy_is_a_one_line_error(monkeypatch: pytest.MonkeyPatch) -> None:
    real = config_module.importlib.util.find_spec

    def no_scipy(name: str, *args: object) -> object:
        return None if name == "scipy" else real(name)

    monkeypatch.setattr(config_module.importlib.util, "find_spec", no_scipy)
    with pytest.raises(ConfigError) as err:
        parse_config({"planner": {"enabled": True}}, "test")
    text = str(err.value)
    assert "\n" not in text and "planner.enabled" in text and "smz-rover[planner]" in text
