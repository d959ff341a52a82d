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
    "FrameMap",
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


class FrameMap:
    """Scenario ENU ↔ one vehicle's LOCAL_NED (its own EKF origin), for the agent's hot loop.

    The exact map goes through geodetic coordinates with PX4's projection (:meth:`exact_to_ned`,
    :meth:`exact_to_enu`). Between two tangent planes a few kilometres apart it is affine to
    within micrometres (the azimuthal equidistant projection deviates from its tangent map by
    ~d³/R²: 2e-7 m at 200 m, 3e-3 m at 5 km), so :meth:`point_to_ned` and :meth:`point_to_enu`
    apply the affine map fitted exactly at the vehicle's origin — ~1 µs instead of two
    projections. Free vectors (velocities, accelerations) use the map's rotation part, which
    differs from the plain ENU ↔ NED permutation by the meridian convergence (~1e-5 rad).
    """

    def __init__(self, scenario_origin: Geodetic, vehicle_origin: Geodetic) -> None:
        self.scenario_origin = scenario_origin
        self.vehicle_origin = vehicle_origin
        self._scenario = LocalProjection(scenario_origin)
        self._vehicle = LocalProjection(vehicle_origin)
        # Affine fit: NED = A·ENU + b, from the exact map at the vehicle origin and unit steps.
        base_enu = np.array(self._scenario.geodetic_to_enu(vehicle_origin))
        b = np.array(self.exact_to_ned(base_enu))
        cols = []
        for k in range(3):
            step = np.zeros(3)
            step[k] = 1.0
            cols.append(np.array(self.exact_to_ned(base_enu + step)) - b)
        A = np.column_stack(cols)
        self._A = A
        self._b = b - A @ base_enu
        self._Ainv = np.linalg.inv(A)
        self._a = tuple(tuple(float(x) for x in row) for row in A)
        self._ai = tuple(tuple(float(x) for x in row) for row in self._Ainv)
        self._bb = tuple(float(x) for x in self._b)

    def exact_to_ned(self, enu_m: ArrayLike) -> tuple[float, float, float]:
        """A scenario-ENU point in the vehicle's LOCAL_NED, through geodetic coordinates."""
        e, n, u = (float(x) for x in enu_m)
        return self._vehicle.project(self._scenario.reproject(n, e, -u))

    def exact_to_enu(self, ned_m: ArrayLike) -> tuple[float, float, float]:
        """A vehicle LOCAL_NED point in scenario ENU, through geodetic coordinates."""
        n, e, d = (float(x) for x in ned_m)
        n2, e2, d2 = self._scenario.project(self._vehicle.reproject(n, e, d))
        return e2, n2, -d2

    def point_to_ned(self, enu_m: ArrayLike) -> tuple[float, float, float]:
        """A scenario-ENU point in the vehicle's LOCAL_NED (affine map)."""
        e, n, u = enu_m[0], enu_m[1], enu_m[2]
        a, b = self._a, self._bb
        return (
            a[0][0] * e + a[0][1] * n + a[0][2] * u + b[0],
            a[1][0] * e + a[1][1] * n + a[1][2] * u + b[1],
            a[2][0] * e + a[2][1] * n + a[2][2] * u + b[2],
        )

    def point_to_enu(self, ned_m: ArrayLike) -> tuple[float, float, float]:
        """A vehicle LOCAL_NED point in scenario ENU (affine map)."""
        b = self._bb
        x, y, z = ned_m[0] - b[0], ned_m[1] - b[1], ned_m[2] - b[2]
        a = self._ai
        return (
            a[0][0] * x + a[0][1] * y + a[0][2] * z,
            a[1][0] * x + a[1][1] * y + a[1][2] * z,
            a[2][0] * x + a[2][1] * y + a[2][2] * z,
        )

    def vector_to_ned(self, enu: ArrayLike) -> tuple[float, float, float]:
        """A free ENU vector in the vehicle's NED axes."""
        e, n, u = enu[0], enu[1], enu[2]
        a = self._a
        return (
            a[0][0] * e + a[0][1] * n + a[0][2] * u,
            a[1][0] * e + a[1][1] * n + a[1][2] * u,
            a[2][0] * e + a[2][1] * n + a[2][2] * u,
        )

    def vector_to_enu(self, ned: ArrayLike) -> tuple[float, float, float]:
        """A free vector of the vehicle's NED axes in ENU."""
        x, y, z = ned[0], ned[1], ned[2]
        a = self._ai
        return (
            a[0][0] * x + a[0][1] * y + a[0][2] * z,
            a[1][0] * x + a[1][1] * y + a[1][2] * z,
            a[2][0] * x + a[2][1] * y + a[2][2] * z,
        )
