"""Benchmarks that print numbers: ``python -m smz_rover.bench NAME``."""
