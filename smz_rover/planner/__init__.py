"""Local map, planner and planner configuration (issue 18).

Pure classes and functions, no I/O, clocks or threads: the service runs them in a
worker thread off the guidance tick. Imports only ``smz_rover.core``, numpy and scipy.
scipy is the optional ``planner`` extra: ``grid`` and ``search`` need it (the distance
transform and Dijkstra), ``config`` does not (a config can be checked without it).
"""
