"""Bernstein arithmetic against independent computations (power basis, quadrature, sampling)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tcpf_core.trajectories import bernstein

COEF = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


def coeffs(max_degree: int = 12, dim: int | None = None) -> st.SearchStrategy[np.ndarray]:
    def build(n: int) -> st.SearchStrategy[np.ndarray]:
        shape = (n + 1,) if dim is None else (n + 1, dim)
        return arrays(np.float64, shape, elements=COEF)

    return st.integers(0, max_degree).flatmap(build)


def power_basis_value(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Σ c_k C(n,k) s^k (1−s)^(n−k) written out term by term (independent of the module)."""
    n = c.shape[0] - 1
    out = np.zeros(s.shape + c.shape[1:])
    for k in range(n + 1):
        w = math.comb(n, k) * s**k * (1.0 - s) ** (n - k)
        out = out + np.multiply.outer(w, c[k])
    return out


S = np.linspace(0.0, 1.0, 37)


@settings(max_examples=60, deadline=None)
@given(coeffs())
def test_evaluate_matches_the_definition(c: np.ndarray) -> None:
    np.testing.assert_allclose(bernstein.evaluate(c, S), power_basis_value(c, S), atol=1e-9)


def test_basis_is_a_partition_of_unity_and_nonnegative() -> None:
    for n in (0, 1, 5, 20):
        b = bernstein.basis(n, S)
        assert b.shape == (S.size, n + 1)
        np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-13)
        assert (b >= 0.0).all()
    assert bernstein.basis(3, 0.25).shape == (4,)
    assert bernstein.basis(3, np.zeros((2, 5))).shape == (2, 5, 4)


@settings(max_examples=60, deadline=None)
@given(coeffs(dim=3), st.floats(0.05, 0.95))
def test_split_halves_trace_the_polynomial(c: np.ndarray, s0: float) -> None:
    left, right = bernstein.split(c, s0)
    u = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(
        bernstein.evaluate(left, u), bernstein.evaluate(c, s0 * u), atol=1e-9
    )
    np.testing.assert_allclose(
        bernstein.evaluate(right, u), bernstein.evaluate(c, s0 + (1 - s0) * u), atol=1e-9
    )
    np.testing.assert_allclose(left[-1], right[0], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(coeffs(dim=2), st.integers(1, 6))
def test_elevation_keeps_the_polynomial(c: np.ndarray, r: int) -> None:
    e = bernstein.elevate(c, r)
    assert e.shape[0] == c.shape[0] + r
    np.testing.assert_allclose(bernstein.evaluate(e, S), bernstein.evaluate(c, S), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(coeffs(dim=3), st.integers(1, 3), st.floats(0.5, 30.0))
def test_derivative_matches_finite_differences(c: np.ndarray, order: int, dur: float) -> None:
    d = bernstein.derivative(c, order, dur)
    t = np.linspace(0.2, 0.8, 7) * dur
    h = 1e-3 * dur

    def f(tt: np.ndarray) -> np.ndarray:
        return bernstein.evaluate(c, tt / dur)

    if order == 1:
        fd = (f(t + h) - f(t - h)) / (2 * h)
    elif order == 2:
        fd = (f(t + h) - 2 * f(t) + f(t - h)) / h**2
    else:
        fd = (f(t + 2 * h) - 2 * f(t + h) + 2 * f(t - h) - f(t - 2 * h)) / (2 * h**3)
    scale = max(1.0, float(np.abs(c).max())) / dur**order
    np.testing.assert_allclose(bernstein.evaluate(d, t / dur), fd, atol=2e-3 * scale * 100)


def test_derivative_of_low_degree_is_zero() -> None:
    d = bernstein.derivative(np.array([[1.0, 2.0], [3.0, 4.0]]), order=2)
    assert d.shape == (1, 2)
    assert not d.any()


@settings(max_examples=60, deadline=None)
@given(coeffs(max_degree=8), coeffs(max_degree=8))
def test_product_is_the_pointwise_product(a: np.ndarray, b: np.ndarray) -> None:
    p = bernstein.product(a, b)
    assert p.shape[0] == a.shape[0] + b.shape[0] - 1
    expected = bernstein.evaluate(a, S) * bernstein.evaluate(b, S)
    np.testing.assert_allclose(bernstein.evaluate(p, S), expected, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(coeffs(max_degree=10, dim=3))
def test_squared_norm_is_the_pointwise_squared_norm(c: np.ndarray) -> None:
    f = bernstein.squared_norm(c)
    expected = np.sum(bernstein.evaluate(c, S) ** 2, axis=1)
    np.testing.assert_allclose(bernstein.evaluate(f, S), expected, atol=1e-8)


@pytest.mark.parametrize("n", [0, 1, 4, 9])
def test_gram_matrix_matches_gauss_legendre_quadrature(n: int) -> None:
    x, w = np.polynomial.legendre.leggauss(n + 2)  # exact for degree 2n + 3 ≥ 2n
    s, w = 0.5 * (x + 1.0), 0.5 * w
    b = bernstein.basis(n, s)
    np.testing.assert_allclose(bernstein.gram_matrix(n), (b * w[:, None]).T @ b, atol=1e-14)


def sampled_min(c: np.ndarray) -> tuple[float, float]:
    s = np.linspace(0.0, 1.0, 20001)
    v = bernstein.evaluate(c, s)
    k = int(np.argmin(v))
    return float(v[k]), float(s[k])


@settings(max_examples=80, deadline=None)
@given(coeffs(max_degree=14))
def test_minimum_encloses_the_sampled_minimum_and_is_tight(c: np.ndarray) -> None:
    tol = 1e-6
    e = bernstein.minimum(c, tol=tol)
    m, _ = sampled_min(c)
    assert e.converged
    assert e.lower <= m + 1e-12  # a lower bound on the true minimum, hence on samples
    assert e.upper - e.lower <= tol + 1e-12
    assert abs(float(bernstein.evaluate(c, e.t_s)) - e.upper) <= 1e-9  # upper is attained
    assert e.upper >= e.lower


@settings(max_examples=60, deadline=None)
@given(coeffs(max_degree=14))
def test_maximum_is_minimum_of_the_negation(c: np.ndarray) -> None:
    mx = bernstein.maximum(c, tol=1e-7)
    mn = bernstein.minimum(-c, tol=1e-7)
    assert mx.upper == pytest.approx(-mn.lower, abs=1e-12)
    assert mx.lower == pytest.approx(-mn.upper, abs=1e-12)
    s = np.linspace(0.0, 1.0, 5001)
    assert bernstein.evaluate(c, s).max() <= mx.upper + 1e-12


def test_minimum_on_a_known_polynomial() -> None:
    # f(s) = (s − 0.3)² on [0, 2] with t = 2 s: min 0 at t = 0.6
    c = bernstein.product(np.array([-0.3, 0.7]), np.array([-0.3, 0.7]))
    e = bernstein.minimum(c, 0.0, 2.0, tol=1e-10)
    assert e.lower <= 0.0 <= e.upper <= 1e-10
    assert e.t_s == pytest.approx(0.6, abs=1e-4)


def test_sqrt_scale_and_threshold_early_exit() -> None:
    # squared distance (s − 0.3)² + 0.04: min distance 0.2 at s = 0.3 (not a dyadic point)
    lin = np.array([-0.3, 0.7])
    c = bernstein.product(lin, lin) + 0.04
    full = bernstein.minimum(c, tol=1e-9, sqrt=True)
    assert full.lower <= 0.2 <= full.upper + 1e-15  # sqrt(0.04) rounds below 0.2
    assert full.upper - full.lower <= 1e-9
    assert full.t_s == pytest.approx(0.3, abs=1e-3)
    proved = bernstein.minimum(c, tol=1e-12, sqrt=True, threshold=0.1)
    assert proved.lower >= 0.1
    assert proved.intervals < bernstein.minimum(c, tol=1e-12, sqrt=True).intervals
    refuted = bernstein.minimum(c, tol=1e-12, sqrt=True, threshold=0.3)
    assert refuted.upper < 0.3


def test_work_limit_reports_not_converged() -> None:
    c = np.array([1.0, -1.0, 2.0, -1.3, 1.0, 0.5, 1.0])
    e = bernstein.minimum(c, tol=1e-15, max_depth=2)
    assert not e.converged
    assert e.lower <= sampled_min(c)[0] <= e.upper


def test_rounding_margin_is_subtracted() -> None:
    c = np.array([2.0, 2.0, 2.0])
    assert bernstein.minimum(c, rounding=0.5).lower <= 1.5
    with pytest.raises(ValueError, match="rounding"):
        bernstein.minimum(c, rounding=-1.0)


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="t1 > t0"):
        bernstein.minimum(np.ones(3), 1.0, 1.0)
    with pytest.raises(ValueError, match="tol"):
        bernstein.minimum(np.ones(3), tol=0.0)
    with pytest.raises(ValueError, match="finite"):
        bernstein.minimum(np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="degree"):
        bernstein.binomials(-1)
