"""The scenario and world types (SPEC 6) and the one geometry kernel, shared by the
simulator and the scenario runners. A leaf: it imports only ``core`` and ``config``."""
