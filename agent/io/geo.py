"""Local east/north metres <-> WGS84, about a site origin.

Local frame: x = east (m), y = north (m), origin at the site's WGS84 origin, on the
tangent plane (equirectangular about the origin latitude; error < 1 cm over 1 km).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_M = 6_378_137.0  # WGS84 equatorial radius


@dataclass(frozen=True)
class Origin:
    lat_deg: float
    lon_deg: float

    @classmethod
    def of(cls, origin) -> Origin:
        """The origin of a site config's `site.origin` (its `lat`, `lon`, WGS84 degrees)."""
        return cls(origin.lat, origin.lon)

    def to_local(self, lat_deg, lon_deg):
        """WGS84 degrees -> (east_m, north_m). Scalars or arrays."""
        lat = np.asarray(lat_deg, dtype=float)
        lon = np.asarray(lon_deg, dtype=float)
        north = np.radians(lat - self.lat_deg) * EARTH_RADIUS_M
        coslat = math.cos(math.radians(self.lat_deg))
        east = np.radians(lon - self.lon_deg) * EARTH_RADIUS_M * coslat
        if north.ndim == 0:
            return float(east), float(north)
        return east, north

    def to_wgs84(self, east_m, north_m):
        """(east_m, north_m) -> (lat_deg, lon_deg). Scalars or arrays."""
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        lat = self.lat_deg + np.degrees(n / EARTH_RADIUS_M)
        lon = self.lon_deg + np.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        if lat.ndim == 0:
            return float(lat), float(lon)
        return lat, lon
