"""Local tangent plane at the mission origin: geodetic <-> NED (flat-earth, WGS-84 radii of curvature).

Good to centimetres over the few kilometres of a mission (Fossen, Handbook section 2.5.2); pure functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True, slots=True)
class Origin:
    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    @property
    def radii_m(self) -> tuple[float, float]:
        """(meridian radius R_N, prime-vertical radius R_E) at the origin's latitude."""
        s = math.sin(math.radians(self.lat_deg))
        d = 1.0 - WGS84_E2 * s * s
        r_e = WGS84_A_M / math.sqrt(d)
        r_n = r_e * (1.0 - WGS84_E2) / d
        return r_n, r_e

    def to_ned(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        r_n, r_e = self.radii_m
        north = math.radians(lat_deg - self.lat_deg) * (r_n + self.alt_m)
        dlon = (lon_deg - self.lon_deg + 180.0) % 360.0 - 180.0
        east = math.radians(dlon) * (r_e + self.alt_m) * math.cos(math.radians(self.lat_deg))
        return north, east

    def to_geodetic(self, north_m: float, east_m: float) -> tuple[float, float]:
        r_n, r_e = self.radii_m
        lat = self.lat_deg + math.degrees(north_m / (r_n + self.alt_m))
        lon = self.lon_deg + math.degrees(east_m / ((r_e + self.alt_m) * math.cos(math.radians(self.lat_deg))))
        lon = (lon + 180.0) % 360.0 - 180.0
        return lat, lon
