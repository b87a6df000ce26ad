"""Registry of the subcommands that live with their packages (sim, run, scenario, ...)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add each package's subcommands; the packages import lazily inside their handlers."""
