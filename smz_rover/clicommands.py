"""Registry of the subcommands that live with their packages (run, sim, ...).

Each package's module is imported only when its subcommand is registered here,
and everything heavy (zenoh, matplotlib) only inside the handlers.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from smz_rover.app import run_command
    from smz_rover.scenario.cli import add_scenario_parser
    from smz_rover.scenario.demo import add_demo_parser
    from smz_rover.scenario.soak import add_soak_parser
    from smz_rover.service.cli import add_run_parser
    from smz_rover.sim.cli import add_sim_parser, sim_command
    from smz_rover.telemetry.certs import add_fleet_certs_parser
    from smz_rover.telemetry.dashboard import add_dashboard_parser
    from smz_rover.telemetry.router import add_fleet_router_parser

    add_demo_parser(sub)
    add_run_parser(sub).set_defaults(handler=run_command)
    add_sim_parser(sub).set_defaults(handler=sim_command)
    add_scenario_parser(sub)
    add_dashboard_parser(sub)
    add_soak_parser(sub)
    add_fleet_certs_parser(sub)
    add_fleet_router_parser(sub)
