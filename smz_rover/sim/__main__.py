"""``python -m smz_rover.sim``: the simulator without the top-level CLI."""

from smz_rover.sim.cli import sim_main

raise SystemExit(sim_main())
