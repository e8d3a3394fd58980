"""The GPS origin and the projection between latitude/longitude and the local NED frame.

The SITL's NED frame is anchored at its GPS origin (``ftc sitl --origin LAT,LON,ALT``);
the SITL reports global positions from it and the daemon turns a ground station's global
targets back into NED with the same projection, so both ends agree to the millimetre.
The projection is the local tangent plane (equirectangular about the origin), accurate
to well under a metre within the few kilometres a multirotor flies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["EARTH_RADIUS_M", "GeoOrigin", "DEFAULT_ORIGIN", "parse_origin"]

EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """Latitude, longitude (degrees) and altitude above mean sea level (m) of NED (0, 0, 0)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and abs(self.lat_deg) < 89.0):
            raise ValueError(f"origin latitude {self.lat_deg} is not in (-89, 89) degrees")
        if not (math.isfinite(self.lon_deg) and abs(self.lon_deg) <= 180.0):
            raise ValueError(f"origin longitude {self.lon_deg} is not in [-180, 180] degrees")
        if not (math.isfinite(self.alt_m) and -500.0 <= self.alt_m <= 9000.0):
            raise ValueError(f"origin altitude {self.alt_m} m is not in [-500, 9000] m")

    def to_global(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(latitude deg, longitude deg, altitude AMSL m) of a NED point."""
        lat = self.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_m - down_m

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """The NED point (m) of a latitude, longitude and altitude AMSL."""
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        east = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return north, east, self.alt_m - alt_m


#: The default field: the Zurich airfield of PX4's own SITL (47.397742 N, 8.545594 E, 488 m).
DEFAULT_ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)


def parse_origin(text: str) -> GeoOrigin:
    """``"LAT,LON,ALT"`` -> :class:`GeoOrigin`.

    Raises
    ------
    ValueError
        Not three numbers, or out of range.
    """
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"origin {text!r}: give LAT,LON,ALT (degrees, degrees, m)")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"origin {text!r}: give LAT,LON,ALT as numbers") from None
    return GeoOrigin(lat, lon, alt)
