"""Quaternion helpers against scipy's independent implementation."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from sim_vehicles.rotations import (
    quat_from_euler,
    quat_from_two_vectors,
    quat_mul,
    quat_normalize,
    quat_to_dcm,
    quat_to_euler,
    rotate,
    rotate_inverse,
    wrap_pi,
)

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = st.tuples(finite, finite, finite, finite).filter(lambda q: sum(c * c for c in q) > 1e-3)
vecs = st.tuples(
    st.floats(-10, 10, allow_nan=False),
    st.floats(-10, 10, allow_nan=False),
    st.floats(-10, 10, allow_nan=False),
)


def scipy_rot(q: tuple[float, float, float, float]) -> Rotation:
    w, x, y, z = q
    return Rotation.from_quat([x, y, z, w])


@settings(max_examples=200, deadline=None)
@given(quats, vecs)
def test_rotate_matches_scipy(q, v) -> None:
    q = quat_normalize(q)
    r = scipy_rot(q)
    assert np.allclose(rotate(q, v), r.apply(v), atol=1e-9)
    assert np.allclose(rotate_inverse(q, v), r.inv().apply(v), atol=1e-9)
    assert np.allclose(np.array(quat_to_dcm(q)), r.as_matrix(), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(quats, quats, vecs)
def test_hamilton_product_composes_rotations(p, q, v) -> None:
    p, q = quat_normalize(p), quat_normalize(q)
    assert np.allclose(rotate(quat_mul(p, q), v), rotate(p, rotate(q, v)), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_euler_zyx_round_trip_and_scipy(roll, pitch, yaw) -> None:
    q = quat_from_euler(roll, pitch, yaw)
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # x, y, z, w
    assert np.allclose(abs(np.dot([q[1], q[2], q[3], q[0]], ref)), 1.0, atol=1e-12)
    r2, p2, y2 = quat_to_euler(q)
    assert math.isclose(r2, roll, abs_tol=1e-9)
    assert math.isclose(p2, pitch, abs_tol=1e-9)
    assert math.isclose(y2, yaw, abs_tol=1e-9)


@settings(max_examples=200, deadline=None)
@given(vecs, vecs)
def test_two_vector_rotation_maps_direction(a, b) -> None:
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-3 or nb < 1e-3:
        return
    q = quat_from_two_vectors(a, b)
    assert np.allclose(np.array(rotate(q, a)) / na, np.array(b) / nb, atol=1e-7)


def test_two_vector_rotation_of_opposite_vectors() -> None:
    q = quat_from_two_vectors((0.0, 0.0, 1.0), (0.0, 0.0, -1.0))
    assert np.allclose(rotate(q, (0.0, 0.0, 1.0)), (0.0, 0.0, -1.0), atol=1e-12)


@given(st.floats(-100.0, 100.0))
def test_wrap_pi(angle) -> None:
    w = wrap_pi(angle)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(angle), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(angle), abs_tol=1e-9)
