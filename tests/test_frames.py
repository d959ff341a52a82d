"""Frames: PX4's local projection round trips, ENU/NED, per-vehicle origins."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcpf_core.frames import (
    Geodetic,
    LocalProjection,
    enu_to_ned,
    ned_to_enu,
    scenario_enu_to_vehicle_ned,
    vehicle_ned_to_scenario_enu,
)

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
local = st.floats(-2000, 2000)


@settings(max_examples=200, deadline=None)
@given(n=local, e=local, d=st.floats(-500, 50))
def test_projection_round_trip(n: float, e: float, d: float) -> None:
    proj = LocalProjection(ORIGIN)
    back = proj.project(proj.reproject(n, e, d))
    assert np.allclose(back, (n, e, d), atol=1e-6)


def test_projection_scale() -> None:
    """One degree of latitude is ~111.2 km on PX4's sphere."""
    proj = LocalProjection(ORIGIN)
    north, east, _ = proj.project(Geodetic(ORIGIN.lat_deg + 1e-3, ORIGIN.lon_deg, 488.0))
    assert north == pytest.approx(6371000.0 * np.radians(1e-3), rel=1e-9)
    assert abs(east) < 1e-6


def test_enu_ned() -> None:
    assert enu_to_ned([1, 2, 3]).tolist() == [2, 1, -3]
    assert ned_to_enu(enu_to_ned([[1, 2, 3], [4, 5, 6]])).tolist() == [[1, 2, 3], [4, 5, 6]]


@settings(max_examples=100, deadline=None)
@given(x=local, y=local, z=st.floats(0, 100), ox=st.floats(-300, 300), oy=st.floats(-300, 300))
def test_vehicle_frame_round_trip(x, y, z, ox, oy) -> None:
    """A vehicle whose EKF origin is elsewhere sees the same point at a shifted LOCAL_NED."""
    vehicle_origin = LocalProjection(ORIGIN).enu_to_geodetic([ox, oy, 0.0])
    ned = scenario_enu_to_vehicle_ned([x, y, z], ORIGIN, vehicle_origin)
    # The shift is the offset between origins, up to the meridian convergence between the two
    # tangent planes (~5e-5 rad per 300 m east at 47° N): a rotation, not a translation.
    tol = 1e-4 * (abs(x - ox) + abs(y - oy)) + 1e-6
    assert ned[0] == pytest.approx(y - oy, abs=tol)
    assert ned[1] == pytest.approx(x - ox, abs=tol)
    assert ned[2] == pytest.approx(-z, abs=1e-6)
    back = vehicle_ned_to_scenario_enu(ned, ORIGIN, vehicle_origin)
    assert np.allclose(back, [x, y, z], atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(
    x=st.floats(-5000, 5000),
    y=st.floats(-5000, 5000),
    z=st.floats(0, 500),
    ox=st.floats(-300, 300),
    oy=st.floats(-300, 300),
)
def test_frame_map_affine_is_exact_to_a_few_mm(x, y, z, ox, oy) -> None:
    """The agent's affine ENU → NED map agrees with the exact geodetic route: < 5 mm at 5 km,
    < 1 µm within 300 m of the vehicle origin."""
    from tcpf_core.frames import FrameMap

    vehicle_origin = LocalProjection(ORIGIN).enu_to_geodetic([ox, oy, 0.0])
    fm = FrameMap(ORIGIN, vehicle_origin)
    p = (x, y, z)
    err = np.linalg.norm(np.subtract(fm.point_to_ned(p), fm.exact_to_ned(p)))
    d = np.hypot(x - ox, y - oy) + z
    assert err < (1e-6 if d < 300 else 5e-3)
    assert np.allclose(fm.point_to_enu(fm.point_to_ned(p)), p, atol=1e-9)
    assert np.allclose(fm.vector_to_enu(fm.vector_to_ned(p)), p, atol=1e-9)
