"""Local map, planner and planner configuration (issue 18).

Pure classes and functions, no I/O, clocks or threads: the service runs them in a
worker thread off the guidance tick. Imports only ``smz_rover.core`` and numpy/scipy
(scipy is the optional ``planner`` extra: importing this package needs it).
"""
