"""Frames and geodesy: scenario ENU, MAVLink NED, geodetic positions, per-vehicle origins.

Scenario geometry is written in a local ENU frame (x east, y north, z up, metres) anchored at
the scenario's geodetic origin. MAVLink's LOCAL_NED of each vehicle is anchored at that
vehicle's own EKF origin (GPS_GLOBAL_ORIGIN), as on PX4 and ArduPilot fleets. Conversions go
through geodetic coordinates with PX4's own local projection (azimuthal equidistant on a sphere
of radius 6 371 000 m, ``lib/geo``), so that a point converted here lands where PX4 puts it.

Free vectors (velocities, accelerations) are converted by the axis permutation alone: the
tangent planes of two origins a few hundred metres apart differ by ~1e-5 rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "EARTH_RADIUS_M",
    "Geodetic",
    "LocalProjection",
    "enu_to_ned",
    "ned_to_enu",
    "scenario_enu_to_vehicle_ned",
    "vehicle_ned_to_scenario_enu",
]

EARTH_RADIUS_M = 6_371_000.0
"""Sphere radius of PX4's local projection (``CONSTANTS_RADIUS_OF_EARTH``)."""


@dataclass(frozen=True)
class Geodetic:
    """A WGS-84 geodetic position."""

    lat_deg: float
    """Latitude, degrees north."""
    lon_deg: float
    """Longitude, degrees east."""
    alt_m: float
    """Altitude above mean sea level, metres."""


def enu_to_ned(v: ArrayLike) -> NDArray[np.float64]:
    """Permute ENU components (..., 3) to NED: (e, n, u) -> (n, e, -u)."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def ned_to_enu(v: ArrayLike) -> NDArray[np.float64]:
    """Permute NED components (..., 3) to ENU: (n, e, d) -> (e, n, -d)."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


@dataclass(frozen=True)
class LocalProjection:
    """PX4's azimuthal equidistant projection about a reference point.

    ``project`` maps geodetic to local NED (north, east, down) metres; ``reproject`` inverts it.
    Altitude maps to down = -(alt - ref.alt_m).
    """

    ref: Geodetic

    def project(self, p: Geodetic) -> tuple[float, float, float]:
        """Geodetic position to local (north_m, east_m, down_m)."""
        lat0 = math.radians(self.ref.lat_deg)
        lon0 = math.radians(self.ref.lon_deg)
        lat = math.radians(p.lat_deg)
        lon = math.radians(p.lon_deg)
        sin0, cos0 = math.sin(lat0), math.cos(lat0)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_dlon = math.cos(lon - lon0)
        arg = min(1.0, max(-1.0, sin0 * sin_lat + cos0 * cos_lat * cos_dlon))
        c = math.acos(arg)
        k = c / math.sin(c) if abs(c) > 0.0 else 1.0
        north = k * (cos0 * sin_lat - sin0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
        east = k * cos_lat * math.sin(lon - lon0) * EARTH_RADIUS_M
        return north, east, -(p.alt_m - self.ref.alt_m)

    def reproject(self, north_m: float, east_m: float, down_m: float) -> Geodetic:
        """Local (north_m, east_m, down_m) to a geodetic position."""
        lat0 = math.radians(self.ref.lat_deg)
        lon0 = math.radians(self.ref.lon_deg)
        sin0, cos0 = math.sin(lat0), math.cos(lat0)
        x = north_m / EARTH_RADIUS_M
        y = east_m / EARTH_RADIUS_M
        c = math.hypot(x, y)
        if c > 0.0:
            sin_c, cos_c = math.sin(c), math.cos(c)
            lat = math.asin(cos_c * sin0 + x * sin_c * cos0 / c)
            lon = lon0 + math.atan2(y * sin_c, c * cos0 * cos_c - x * sin0 * sin_c)
        else:
            lat, lon = lat0, lon0
        return Geodetic(math.degrees(lat), math.degrees(lon), self.ref.alt_m - down_m)

    def enu_to_geodetic(self, enu_m: ArrayLike) -> Geodetic:
        """A point of this origin's ENU frame to a geodetic position."""
        e, n, u = (float(x) for x in np.asarray(enu_m, dtype=float))
        return self.reproject(n, e, -u)

    def geodetic_to_enu(self, p: Geodetic) -> NDArray[np.float64]:
        """A geodetic position to this origin's ENU frame."""
        n, e, d = self.project(p)
        return np.array([e, n, -d])


def scenario_enu_to_vehicle_ned(
    enu_m: ArrayLike, scenario_origin: Geodetic, vehicle_origin: Geodetic
) -> NDArray[np.float64]:
    """A point of the scenario ENU frame in a vehicle's LOCAL_NED frame (its own EKF origin)."""
    geo = LocalProjection(scenario_origin).enu_to_geodetic(enu_m)
    return np.array(LocalProjection(vehicle_origin).project(geo))


def vehicle_ned_to_scenario_enu(
    ned_m: ArrayLike, scenario_origin: Geodetic, vehicle_origin: Geodetic
) -> NDArray[np.float64]:
    """A point of a vehicle's LOCAL_NED frame in the scenario ENU frame."""
    n, e, d = (float(x) for x in np.asarray(ned_m, dtype=float))
    geo = LocalProjection(vehicle_origin).reproject(n, e, d)
    return LocalProjection(scenario_origin).geodetic_to_enu(geo)
