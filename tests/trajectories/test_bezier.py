"""Bézier curves: evaluation, derivatives, split, elevation, bounds and arc length."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tcpf_core.trajectories.bezier import BezierCurve

POINT = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)


@st.composite
def curves(draw: st.DrawFn, max_degree: int = 12) -> BezierCurve:
    n = draw(st.integers(1, max_degree))
    pts = draw(arrays(np.float64, (n + 1, 3), elements=POINT))
    t0 = draw(st.floats(-5.0, 5.0))
    dur = draw(st.floats(0.5, 40.0))
    return BezierCurve(pts, t0, t0 + dur)


def times(c: BezierCurve, k: int = 41) -> np.ndarray:
    return np.linspace(c.t0_s, c.t1_s, k)


@settings(max_examples=60, deadline=None)
@given(curves())
def test_basis_evaluation_agrees_with_de_casteljau(c: BezierCurve) -> None:
    t = times(c)
    np.testing.assert_allclose(c(t), c.evaluate_de_casteljau(t), atol=1e-9)
    assert c(c.t0_s).shape == (3,)
    np.testing.assert_allclose(c(c.t0_s), c.control_points[0], atol=1e-12)
    np.testing.assert_allclose(c(c.t1_s), c.control_points[-1], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(curves(), st.floats(0.02, 0.98))
def test_split_preserves_the_curve(c: BezierCurve, frac: float) -> None:
    ts = c.t0_s + frac * c.duration_s
    left, right = c.split(ts)
    assert (left.t0_s, left.t1_s, right.t0_s, right.t1_s) == (c.t0_s, ts, ts, c.t1_s)
    tl = np.linspace(c.t0_s, ts, 17)
    tr = np.linspace(ts, c.t1_s, 17)
    scale = max(1.0, float(np.abs(c.control_points).max()))
    np.testing.assert_allclose(left(tl), c(tl), atol=1e-10 * scale)
    np.testing.assert_allclose(right(tr), c(tr), atol=1e-10 * scale)


@settings(max_examples=60, deadline=None)
@given(curves(), st.integers(1, 5))
def test_elevation_preserves_the_curve(c: BezierCurve, r: int) -> None:
    e = c.elevate(r)
    assert e.degree == c.degree + r
    t = times(c)
    np.testing.assert_allclose(
        e(t), c(t), atol=1e-9 * max(1.0, float(np.abs(c.control_points).max()))
    )
    assert c.to_degree(c.degree) is c


@settings(max_examples=40, deadline=None)
@given(curves(max_degree=8), st.floats(-0.5, 0.4), st.floats(0.6, 1.5))
def test_restrict_reparametrises_the_same_polynomial(c: BezierCurve, a: float, b: float) -> None:
    ta, tb = c.t0_s + a * c.duration_s, c.t0_s + b * c.duration_s
    r = c.restrict(ta, tb)
    t = np.linspace(ta, tb, 13)
    scale = max(1.0, float(np.abs(c.control_points).max()))
    np.testing.assert_allclose(r(t), c(t), atol=1e-8 * scale)


@settings(max_examples=40, deadline=None)
@given(curves(max_degree=10))
def test_derivatives_match_finite_differences(c: BezierCurve) -> None:
    t = c.t0_s + c.duration_s * np.linspace(0.1, 0.9, 9)
    h = 1e-4 * c.duration_s
    scale = max(1.0, float(np.abs(c.control_points).max()))
    v, a, j = c.derivative(1), c.derivative(2), c.derivative(3)
    assert (v.degree, a.degree) == (c.degree - 1, max(c.degree - 2, 0))
    fd_v = (c(t + h) - c(t - h)) / (2 * h)
    fd_a = (v(t + h) - v(t - h)) / (2 * h)
    fd_j = (a(t + h) - a(t - h)) / (2 * h)
    for exact, fd, order in ((v, fd_v, 1), (a, fd_a, 2), (j, fd_j, 3)):
        tol = 1e-5 * scale * c.degree**3 / c.duration_s**order
        np.testing.assert_allclose(exact(t), fd, atol=tol)


@settings(max_examples=40, deadline=None)
@given(curves(max_degree=10))
def test_bounds_contain_the_curve_and_refine_to_tolerance(c: BezierCurve) -> None:
    t = times(c, 4001)
    pts = c(t)
    hull_lo, hull_hi = c.hull_bounds()
    assert (pts >= hull_lo - 1e-9).all() and (pts <= hull_hi + 1e-9).all()
    lo, hi = c.coordinate_bounds(tol=1e-6)
    assert (pts >= lo - 1e-9).all() and (pts <= hi + 1e-9).all()
    # tight: within tol of the sampled extremes (samples are inside the true range)
    assert (pts.min(axis=0) - lo <= 1e-6 + _sampling_gap(c)).all()
    assert (hi - pts.max(axis=0) <= 1e-6 + _sampling_gap(c)).all()
    assert (lo >= hull_lo - 1e-12).all() and (hi <= hull_hi + 1e-12).all()


def _sampling_gap(c: BezierCurve) -> float:
    """How far 4001 uniform samples can miss an extremum: |c'| max · h/2 (c' ≤ hull of c')."""
    d = c.derivative(1)
    speed = float(np.abs(d.control_points).max())
    return speed * c.duration_s / 4000 / 2 + 1e-12


@settings(max_examples=40, deadline=None)
@given(curves(max_degree=8))
def test_norm_bounds_bracket_the_sampled_maximum(c: BezierCurve) -> None:
    e = c.norm_bounds(1e-6)
    norms = np.linalg.norm(c(times(c, 4001)), axis=1)
    assert norms.max() <= e.upper + 1e-9
    assert e.upper - e.lower <= 1e-6 + 1e-12
    assert np.linalg.norm(c(e.t_s)) == pytest.approx(e.lower, abs=1e-8)


def test_arc_length_of_a_straight_segment_is_exact() -> None:
    seg = BezierCurve(np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 12.0]]), 0.0, 2.0).elevate(5)
    res = seg.arc_length(1e-12)
    assert res.length_m == pytest.approx(13.0, abs=1e-11)


def test_arc_length_of_a_circle_arc_approximation() -> None:
    # quarter-circle cubic (k = 0.5523): compare with a dense polyline
    k = 0.5522847498
    c = BezierCurve(np.array([[1.0, 0.0, 0.0], [1.0, k, 0.0], [k, 1.0, 0.0], [0.0, 1.0, 0.0]]))
    res = c.arc_length(1e-10)
    pts = c(np.linspace(0.0, 1.0, 400_001))
    poly = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    assert res.length_m == pytest.approx(poly, abs=1e-9)
    assert res.error_estimate_m <= 1e-10
    assert res.length_m == pytest.approx(np.pi / 2, rel=1e-3)


def test_arc_length_with_stops_at_the_ends() -> None:
    # rest to rest: the speed vanishes at both ends
    p = np.array([[0.0, 0.0, 0.0]] * 2 + [[5.0, 1.0, 2.0]] + [[10.0, 0.0, 0.0]] * 2)
    c = BezierCurve(p, 0.0, 7.0)
    res = c.arc_length(1e-9)
    pts = c(np.linspace(0.0, 7.0, 400_001))
    assert res.length_m == pytest.approx(
        np.linalg.norm(np.diff(pts, axis=0), axis=1).sum(), abs=1e-8
    )


def test_difference_of_curves_matches_degrees() -> None:
    a = BezierCurve(np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0]]), 0.0, 4.0)
    b = BezierCurve(np.array([[1.0, 1.0], [2.0, 0.0]]), 0.0, 4.0)
    d = a - b
    t = np.linspace(0.0, 4.0, 9)
    assert d.degree == 2
    np.testing.assert_allclose(d(t), a(t) - b(t), atol=1e-12)
    with pytest.raises(ValueError, match="different intervals"):
        _ = a - BezierCurve(b.control_points, 0.0, 5.0)


def test_invalid_curves_are_rejected() -> None:
    with pytest.raises(ValueError, match="shape"):
        BezierCurve(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        BezierCurve(np.array([[0.0, np.inf]]))
    with pytest.raises(ValueError, match="t1_s > t0_s"):
        BezierCurve(np.zeros((2, 3)), 1.0, 1.0)
    c = BezierCurve(np.zeros((3, 3)), 0.0, 1.0)
    with pytest.raises(ValueError, match="inside"):
        c.split(1.0)
    with pytest.raises(ValueError, match="lower the degree"):
        c.to_degree(1)
    assert not c.control_points.flags.writeable
