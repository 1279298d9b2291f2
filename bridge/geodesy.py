"""The scenario's local ENU frame on the WGS-84 ellipsoid (pymap3d does the
geodesy; nothing here is hand-written).

The origin ("home") is a geodetic point on the ground under the scenario's
(0, 0, 0): east and north in metres from it, up in metres above it. MAVLink
altitudes are above mean sea level; home's altitude is taken as AMSL too, so
up = AMSL − home altitude (the geoid–ellipsoid offset cancels over a local
map of a few kilometres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

DEFAULT_HOME = (-35.363261, 149.165230, 584.0)
"""ArduPilot SITL's default home (CMAC, Canberra), so a scenario flown on SITL
and on the simulator's MAVLink face share one frame without options."""


@dataclass(frozen=True)
class LocalFrame:
    """ENU metres ↔ latitude, longitude (degrees) and altitude AMSL (metres)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"home latitude must be in [-90, 90] degrees, got {self.lat_deg}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"home longitude must be in [-180, 180] degrees, got {self.lon_deg}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"home altitude must be finite, got {self.alt_m}")

    @classmethod
    def parse(cls, text: str) -> LocalFrame:
        """``"LAT,LON,ALT"`` (degrees, degrees, metres AMSL)."""
        parts = text.split(",")
        if len(parts) != 3:
            raise ValueError(f"home must be LAT,LON,ALT (degrees, degrees, metres), got {text!r}")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"home must be three numbers LAT,LON,ALT, got {text!r}") from None
        return cls(lat, lon, alt)

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, self.lat_deg, self.lon_deg, self.alt_m)
        return float(e), float(n), float(u)

    def to_geodetic(self, east_m: float, north_m: float, up_m: float) -> tuple[float, float, float]:
        lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, self.lat_deg, self.lon_deg, self.alt_m)
        return float(lat), float(lon), float(alt)
