"""Flat-earth conversion between the local ``[north, east]`` frame and lat/lon.

The constants are ArduPilot's (``Location::get_distance_NE`` /
``offset``): 0.011131884502145034 m per 1e-7 degree of latitude, longitude scaled
by cos(latitude) of the origin. Over a scenario's few hundred metres the error of
the flat-earth approximation is millimetres.
"""

from __future__ import annotations

import math

LATLON_TO_M = 0.011131884502145034  # metres per 1e-7 degree (ArduPilot's LATLON_TO_M)


class FlatEarth:
    """Converts with a fixed origin (degrees, metres)."""

    __slots__ = ("_lon_scale", "alt_m", "lat", "lon")

    def __init__(self, lat: float, lon: float, alt_m: float = 0.0) -> None:
        self.lat, self.lon, self.alt_m = lat, lon, alt_m
        self._lon_scale = max(math.cos(math.radians(lat)), 0.01)

    def to_global_e7(self, north: float, east: float) -> tuple[int, int]:
        """Local metres -> (lat, lon) in degE7 (MAVLink's integer form)."""
        lat = round(self.lat * 1e7 + north / LATLON_TO_M)
        lon = round(self.lon * 1e7 + east / (LATLON_TO_M * self._lon_scale))
        return lat, lon

    def to_local(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        """(lat, lon) in degE7 -> local (north, east) metres."""
        north = (lat_e7 - self.lat * 1e7) * LATLON_TO_M
        east = (lon_e7 - self.lon * 1e7) * LATLON_TO_M * self._lon_scale
        return north, east
