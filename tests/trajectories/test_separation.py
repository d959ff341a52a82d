"""Certified separation and limits: bounds below the true minimum, tight, correct verdicts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import minimize_scalar

from tcpf_core.trajectories.bezier import BezierCurve
from tcpf_core.trajectories.separation import (
    certify_fleet_separation,
    certify_limit,
    certify_separation,
)
from tcpf_core.trajectories.trajectory import Trajectory

TOL_M = 1e-3
POINT = st.floats(-60.0, 60.0, allow_nan=False, allow_infinity=False)


@st.composite
def curve_pairs(draw: st.DrawFn) -> tuple[BezierCurve, BezierCurve]:
    n = draw(st.integers(1, 10))
    m = draw(st.integers(1, 10))
    t_f = draw(st.floats(1.0, 30.0))
    a = draw(arrays(np.float64, (n + 1, 3), elements=POINT))
    b = draw(arrays(np.float64, (m + 1, 3), elements=POINT))
    return BezierCurve(a, 0.0, t_f), BezierCurve(b, 0.0, t_f)


def true_minimum(a: BezierCurve, b: BezierCurve) -> float:
    """Dense sampling, then a bounded scalar minimisation around the best samples: an
    independent estimate of the minimum distance (from above)."""
    t = np.linspace(0.0, a.t1_s, 20001)
    d = np.linalg.norm(a(t) - b(t), axis=1)
    best = float(d.min())
    h = t[1] - t[0]
    for k in np.argsort(d)[:5]:
        lo, hi = max(0.0, t[k] - h), min(a.t1_s, t[k] + h)
        res = minimize_scalar(
            lambda x: float(np.linalg.norm(a(x) - b(x))),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-12},
        )
        best = min(best, float(res.fun))
    return best


@settings(max_examples=80, deadline=None)
@given(curve_pairs())
def test_certified_bound_is_below_the_true_minimum_and_tight(pair: tuple) -> None:
    a, b = pair
    cert = certify_separation(a, b, 0.0, tol_m=TOL_M)
    m = true_minimum(a, b)
    assert cert.lower_m <= m + 1e-9
    assert cert.upper_m - cert.lower_m <= TOL_M + 1e-12
    assert cert.upper_m >= m - 1e-9  # upper is attained, so ≥ the minimum
    assert m - cert.lower_m <= TOL_M + 1e-9  # tight within the stated tolerance
    assert float(np.linalg.norm(a(cert.t_min_s) - b(cert.t_min_s))) == pytest.approx(
        cert.upper_m, abs=1e-9
    )


@settings(max_examples=60, deadline=None)
@given(curve_pairs(), st.floats(0.0, 80.0))
def test_verdict_agrees_with_the_minimum(pair: tuple, d: float) -> None:
    a, b = pair
    for early in (False, True):
        cert = certify_separation(a, b, d, tol_m=TOL_M, early_exit=early)
        m = true_minimum(a, b)
        if cert.status == "certified":
            assert m >= d - 1e-9
        elif cert.status == "violated":
            assert m < d
        else:
            assert abs(m - d) <= TOL_M + 1e-9
        if not early:
            assert cert.upper_m - cert.lower_m <= TOL_M + 1e-12


def test_parallel_lines_are_exactly_their_offset_apart() -> None:
    p = np.array([[0.0, 0.0, 10.0], [0.0, 150.0, 10.0]])
    a = BezierCurve(p, 0.0, 20.0).elevate(8)
    b = BezierCurve(p + np.array([7.0, 0.0, 0.0]), 0.0, 20.0).elevate(8)
    cert = certify_separation(a, b, 7.0)
    assert cert.lower_m <= 7.0 <= cert.upper_m
    assert cert.lower_m == pytest.approx(7.0, abs=1e-9)  # the rounding margin is tiny...
    assert cert.status in ("certified", "undecided")  # ...but exact equality is not provable
    assert certify_separation(a, b, 7.0 - 1e-6).status == "certified"
    assert certify_separation(a, b, 7.0 + 1e-6).status == "violated"


def test_crossing_paths_are_refuted() -> None:
    a = BezierCurve(np.array([[-10.0, 0.0, 20.0], [10.0, 150.0, 20.0]]), 0.0, 19.86)
    b = BezierCurve(np.array([[10.0, 0.0, 20.0], [-10.0, 150.0, 20.0]]), 0.0, 19.86)
    cert = certify_separation(a, b, 10.0)
    assert cert.status == "violated" and not cert.certified
    assert cert.upper_m <= TOL_M
    assert cert.t_min_s == pytest.approx(19.86 / 2, abs=1e-3)


def test_sampling_can_miss_what_the_bound_catches() -> None:
    # a brief close approach between two samples of a coarse grid
    a = BezierCurve(np.array([[0.0, 0.0, 0.0], [0.0, 10.0, 0.0]]), 0.0, 10.0).elevate(5)
    b = BezierCurve(np.array([[-55.0, 5.55, 0.0], [45.0, 5.55, 0.0]]), 0.0, 10.0).elevate(5)
    coarse = np.linspace(0.0, 10.0, 11)
    sampled = float(np.linalg.norm(a(coarse) - b(coarse), axis=1).min())
    cert = certify_separation(a, b, 1.0)
    assert sampled > 1.0  # samples say "fine"
    assert cert.status == "violated"  # the curves actually come within 0.05 m
    assert cert.upper_m < 0.06 and cert.t_min_s == pytest.approx(5.5, abs=1e-2)


def test_fleet_certifies_every_pair_in_order() -> None:
    rng = np.random.default_rng(3)
    trajs = {
        vid: Trajectory.from_control_points(rng.normal(scale=30.0, size=(8, 3)), 10.0)
        for vid in (2, 5, 7, 9)
    }
    certs = certify_fleet_separation(trajs, 1.0)
    assert [c.vehicles for c in certs] == [(2, 5), (2, 7), (2, 9), (5, 7), (5, 9), (7, 9)]
    for c in certs:
        assert c.vehicles is not None
        i, j = c.vehicles
        single = certify_separation(trajs[i], trajs[j], 1.0)
        assert (c.lower_m, c.upper_m, c.status) == (single.lower_m, single.upper_m, single.status)


@settings(max_examples=40, deadline=None)
@given(
    arrays(np.float64, st.tuples(st.integers(2, 10), st.just(3)), elements=POINT),
    st.floats(0.0, 100.0),
)
def test_speed_limit_certificate(points: np.ndarray, limit: float) -> None:
    curve = BezierCurve(points, 0.0, 5.0)
    vel = curve.derivative(1)
    speeds = np.linalg.norm(vel(np.linspace(0.0, 5.0, 20001)), axis=1)
    cert = certify_limit(vel, limit, tol=1e-3)
    assert speeds.max() <= cert.upper + 1e-9
    assert cert.upper - cert.lower <= 1e-3 + 1e-12
    if cert.status == "certified":
        assert speeds.max() <= limit + 1e-9
    elif cert.status == "violated":
        assert cert.lower > limit
        assert float(np.linalg.norm(vel(cert.t_max_s))) == pytest.approx(cert.lower, abs=1e-9)


def test_bad_thresholds_are_rejected() -> None:
    c = BezierCurve(np.zeros((2, 3)), 0.0, 1.0)
    with pytest.raises(ValueError, match="d_m"):
        certify_separation(c, c, -1.0)
    with pytest.raises(ValueError, match="limit"):
        certify_limit(c, -1.0)
