"""Bernstein polynomials: the arithmetic under Bézier curves and their certified bounds.

A polynomial of degree ``n`` on ``[t0, t1]`` in Bernstein form is

    f(t) = Σ_{k=0..n} c_k · C(n, k) · s^k · (1 − s)^(n−k),    s = (t − t0) / (t1 − t0).

The coefficients ``c`` are stored as an array of shape ``(n + 1, ...)``: the first axis runs
over the coefficients, trailing axes are components (a Bézier curve in R³ has ``(n + 1, 3)``).
Every function here is pure and works on the normalised parameter ``s ∈ [0, 1]`` unless it takes
an interval.

Two properties carry the certified bounds of this package:

* **range enclosure**: for ``s ∈ [0, 1]``, ``min_k c_k ≤ f(s) ≤ max_k c_k`` (the basis is a
  partition of unity with non-negative terms), and ``f(0) = c_0``, ``f(1) = c_n`` exactly;
* **subdivision**: the coefficients of ``f`` restricted to ``[0, 1/2]`` and ``[1/2, 1]`` are
  linear images of ``c`` (de Casteljau), and the enclosure gap shrinks as O(h²) with the width
  ``h`` of a subinterval, so branch and bound (:func:`minimum`, :func:`maximum`) converges fast.

Products are exact in Bernstein form: the product of degree-``m`` and degree-``n`` polynomials
has degree ``m + n`` and coefficients
``Σ_{i+j=k} C(m,i) C(n,j) / C(m+n,k) · a_i b_j`` (:func:`product`). The squared distance
between two curves is therefore a Bernstein polynomial whose coefficients are computed, not
sampled.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Enclosure",
    "basis",
    "basis_rows",
    "binomials",
    "derivative",
    "derivative_matrix",
    "elevate",
    "elevation_matrix",
    "evaluate",
    "gram_matrix",
    "maximum",
    "minimum",
    "product",
    "split",
    "squared_norm",
    "squared_norm_rounding",
    "subdivision_matrices",
]

FloatArray = NDArray[np.float64]

_EPS = float(np.finfo(np.float64).eps)

# ---------------------------------------------------------------------------------- tables


@cache
def _binomials(n: int) -> FloatArray:
    row = np.array([math.comb(n, k) for k in range(n + 1)], dtype=np.float64)
    row.setflags(write=False)
    return row


def binomials(n: int) -> FloatArray:
    """``[C(n, 0), ..., C(n, n)]`` as floats (exact while C(n, k) < 2⁵³, i.e. n ≤ 56;
    correctly rounded beyond).

    The returned array is shared and read-only.
    """
    if n < 0:
        raise ValueError(f"degree must be >= 0, got {n}")
    return _binomials(n)


def basis_rows(n: int, flat: FloatArray) -> FloatArray:
    """Basis of degree ``n`` at the 1-D parameters ``flat``, shape ``(n + 1, m)`` (row k = B_k).

    The transposed layout of :func:`basis`, which is the fast one for ``coeffsᵀ @ rows``.
    """
    m = flat.shape[0]
    rows = np.empty((n + 1, m))
    co_rows = np.empty((n + 1, m))
    rows[0] = 1.0
    co_rows[n] = 1.0
    one_minus = 1.0 - flat
    for k in range(1, n + 1):
        np.multiply(rows[k - 1], flat, out=rows[k])
        np.multiply(co_rows[n - k + 1], one_minus, out=co_rows[n - k])
    rows *= co_rows
    rows *= binomials(n)[:, None]
    return rows


def basis(n: int, s: ArrayLike) -> FloatArray:
    """Bernstein basis of degree ``n`` at parameters ``s``.

    Parameters
    ----------
    n
        Degree, ``>= 0``.
    s
        Parameter(s); any shape. Values outside ``[0, 1]`` evaluate the polynomial extension.

    Returns
    -------
    numpy.ndarray
        Shape ``s.shape + (n + 1,)``: ``B[..., k] = C(n, k) s^k (1 − s)^(n − k)``.
    """
    s_arr = np.asarray(s, dtype=np.float64)
    rows = basis_rows(n, s_arr.reshape(-1))
    return rows.T.reshape((*s_arr.shape, n + 1))


def evaluate(coeffs: ArrayLike, s: ArrayLike) -> FloatArray:
    """Value of the Bernstein polynomial with coefficients ``coeffs`` at ``s``.

    Returns an array of shape ``s.shape + coeffs.shape[1:]``.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    s_arr = np.asarray(s, dtype=np.float64)
    n = c.shape[0] - 1
    rows = basis_rows(n, s_arr.reshape(-1))  # (n + 1, m)
    values = c.reshape(n + 1, -1).T @ rows  # (components, m)
    return values.T.reshape(s_arr.shape + c.shape[1:])


# ------------------------------------------------------------------------------ operations


@cache
def _derivative_matrix(n: int, order: int) -> FloatArray:
    d = np.eye(n + 1)
    scale = 1.0
    for r in range(order):
        d = d[1:] - d[:-1]
        scale *= n - r
    out = d * scale
    out.setflags(write=False)
    return out


def derivative_matrix(n: int, order: int = 1) -> FloatArray:
    """Matrix ``D`` with ``D @ c`` = coefficients of ``d^r f / ds^r`` (degree ``n − r``).

    ``D = n!/(n−r)! · Δ^r`` where ``Δ`` is the forward difference; shape ``(n − r + 1, n + 1)``.
    For ``order > n`` the derivative is the zero polynomial of degree 0 (shape ``(1, n + 1)``).
    """
    if order < 0:
        raise ValueError(f"derivative order must be >= 0, got {order}")
    if order > n:
        out = np.zeros((1, n + 1))
        out.setflags(write=False)
        return out
    return _derivative_matrix(n, order)


def derivative(coeffs: ArrayLike, order: int = 1, duration: float = 1.0) -> FloatArray:
    """Coefficients of the ``order``-th derivative with respect to ``t`` on an interval of
    length ``duration`` (``d/dt = (1/duration) d/ds``)."""
    c = np.asarray(coeffs, dtype=np.float64)
    if not duration > 0.0:
        raise ValueError(f"duration must be > 0, got {duration}")
    d = derivative_matrix(c.shape[0] - 1, order)
    return np.tensordot(d, c, axes=([1], [0])) / duration**order


@cache
def _elevation_matrix(n: int, r: int) -> FloatArray:
    # c'_k = Σ_i C(n, i) C(r, k − i) / C(n + r, k) c_i
    e = np.zeros((n + r + 1, n + 1))
    for k in range(n + r + 1):
        for i in range(max(0, k - r), min(n, k) + 1):
            e[k, i] = math.comb(n, i) * math.comb(r, k - i) / math.comb(n + r, k)
    e.setflags(write=False)
    return e


def elevation_matrix(n: int, r: int = 1) -> FloatArray:
    """Matrix ``E`` (shape ``(n + r + 1, n + 1)``) raising the degree from ``n`` to ``n + r``
    without changing the polynomial."""
    if r < 0:
        raise ValueError(f"degree elevation must be >= 0, got {r}")
    return _elevation_matrix(n, r)


def elevate(coeffs: ArrayLike, r: int = 1) -> FloatArray:
    """Coefficients of the same polynomial in the Bernstein basis of degree ``n + r``."""
    c = np.asarray(coeffs, dtype=np.float64)
    return np.tensordot(elevation_matrix(c.shape[0] - 1, r), c, axes=([1], [0]))


def split(coeffs: ArrayLike, s: float = 0.5) -> tuple[FloatArray, FloatArray]:
    """De Casteljau subdivision at ``s``: coefficients on ``[0, s]`` and on ``[s, 1]``.

    Each half is re-parametrised over ``[0, 1]``. The two halves share the value at ``s``
    (the last coefficient of the left half equals the first of the right half).
    """
    c = np.array(coeffs, dtype=np.float64)
    n = c.shape[0] - 1
    left = np.empty_like(c)
    right = np.empty_like(c)
    left[0] = c[0]
    right[n] = c[n]
    for r in range(1, n + 1):
        c[: n - r + 1] = (1.0 - s) * c[: n - r + 1] + s * c[1 : n - r + 2]
        left[r] = c[0]
        right[n - r] = c[n - r]
    return left, right


@cache
def _subdivision_matrices(n: int, s: float) -> tuple[FloatArray, FloatArray]:
    left, right = split(np.eye(n + 1), s)
    left.setflags(write=False)
    right.setflags(write=False)
    return left, right


def subdivision_matrices(n: int, s: float = 0.5) -> tuple[FloatArray, FloatArray]:
    """Matrices ``(L, R)`` with ``L @ c``, ``R @ c`` the coefficients on ``[0, s]``, ``[s, 1]``.

    Rows of both are non-negative and sum to one (convex combinations), which bounds the
    rounding error of one subdivision by ``(n + 1) ε max|c|``.
    """
    return _subdivision_matrices(n, float(s))


@cache
def _product_weights(m: int, n: int) -> FloatArray:
    w = np.zeros((m + n + 1, m + 1, n + 1))
    for i in range(m + 1):
        for j in range(n + 1):
            w[i + j, i, j] = math.comb(m, i) * math.comb(n, j) / math.comb(m + n, i + j)
    w.setflags(write=False)
    return w


def product(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Coefficients of the product ``f·g`` (degree ``m + n``), component-wise on trailing axes.

    ``a`` has shape ``(m + 1, ...)`` and ``b`` shape ``(n + 1, ...)``; trailing axes broadcast.
    """
    a_arr = np.asarray(a, dtype=np.float64)
    b_arr = np.asarray(b, dtype=np.float64)
    w = _product_weights(a_arr.shape[0] - 1, b_arr.shape[0] - 1)
    outer = a_arr[:, None, ...] * b_arr[None, :, ...]
    return np.tensordot(w, outer, axes=([1, 2], [0, 1]))


def squared_norm(coeffs: ArrayLike) -> FloatArray:
    """Coefficients (degree ``2n``, shape ``(2n + 1,)``) of ``‖c(s)‖²`` for a vector curve
    with coefficients of shape ``(n + 1, dim)``."""
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"expected coefficients of shape (n + 1, dim), got {c.shape}")
    n = c.shape[0] - 1
    w = _product_weights(n, n)
    gram = c @ c.T
    return np.tensordot(w, gram, axes=([1, 2], [0, 1]))


def squared_norm_rounding(coeffs: ArrayLike) -> float:
    """A bound on the rounding error of :func:`squared_norm` (units of ‖c‖²).

    Each coefficient is a convex combination of dot products ``c_i·c_j``, so its error is at
    most ``(2n + dim + 2) ε max‖c_i‖²``; coefficients that were themselves computed (a
    difference of curves, an elevation) carry a relative error of a few ε, which the factor 8
    covers.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    big = float((c * c).sum(axis=1).max())
    return 8.0 * (2 * (c.shape[0] - 1) + c.shape[1] + 2) * _EPS * big


@cache
def _gram_matrix(n: int) -> FloatArray:
    g = np.empty((n + 1, n + 1))
    for i in range(n + 1):
        for j in range(n + 1):
            g[i, j] = math.comb(n, i) * math.comb(n, j) / ((2 * n + 1) * math.comb(2 * n, i + j))
    g.setflags(write=False)
    return g


def gram_matrix(n: int) -> FloatArray:
    """``G[i, j] = ∫_0^1 B_i^n(s) B_j^n(s) ds = C(n,i) C(n,j) / ((2n+1) C(2n, i+j))``.

    With it ``∫_0^1 ‖f(s)‖² ds = Σ_ij G_ij c_i·c_j`` exactly: quadratic costs such as
    ``∫‖p̈‖² dt`` are exact quadratic forms in the control points.
    """
    return _gram_matrix(n)


# ------------------------------------------------------------------------- branch and bound


@dataclass(frozen=True)
class Enclosure:
    """A certified enclosure ``lower ≤ extremum ≤ upper`` of a polynomial over an interval.

    For a minimum, ``lower`` comes from Bernstein coefficients (the certificate) and ``upper``
    is a value the polynomial attains at ``t_s``; for a maximum, ``upper`` is the certificate
    and ``lower`` the attained value at ``t_s``.
    """

    lower: float
    """Lower end of the enclosure."""
    upper: float
    """Upper end of the enclosure."""
    t_s: float
    """Where the attained value (the non-certificate end) was found."""
    converged: bool
    """Whether the requested tolerance (or an early-exit threshold) was reached."""
    intervals: int
    """How many subintervals were bounded (work done)."""

    @property
    def width(self) -> float:
        """``upper − lower``."""
        return self.upper - self.lower


def _identity(x: FloatArray) -> FloatArray:
    return x


def _sqrt_pos(x: FloatArray) -> FloatArray:
    return np.sqrt(np.maximum(x, 0.0))


def _neg_sqrt_neg(x: FloatArray) -> FloatArray:
    return -np.sqrt(np.maximum(-x, 0.0))


def minimum(
    coeffs: ArrayLike,
    t0: float = 0.0,
    t1: float = 1.0,
    *,
    tol: float = 1e-9,
    sqrt: bool = False,
    threshold: float | None = None,
    max_depth: int = 50,
    max_intervals: int = 200_000,
    rounding: float = 0.0,
) -> Enclosure:
    """Certified enclosure of ``min_{t ∈ [t0, t1]} f(t)`` by Bernstein branch and bound.

    Subintervals are bisected breadth first; a subinterval is discarded once its coefficient
    minimum (a lower bound on ``f`` there) is within ``tol`` of the best value attained so far
    (end points of subintervals are exact values). The result satisfies
    ``lower ≤ min f ≤ upper`` and, when ``converged``, ``upper − lower ≤ tol``.

    Parameters
    ----------
    coeffs
        Bernstein coefficients, shape ``(n + 1,)``.
    t0, t1
        The interval the coefficients are defined on (``t1 > t0``).
    tol
        Absolute tolerance on the enclosure width.
    sqrt
        Apply ``tol`` (and report ``lower``/``upper``) in terms of ``sqrt(max(f, 0))``: use it
        when ``f`` is a squared norm and the tolerance is on the norm.
    threshold
        Stop as soon as the minimum is decided against it: ``lower ≥ threshold`` (proved) or
        ``upper < threshold`` (disproved). In the ``sqrt`` scale if ``sqrt`` is set.
    max_depth, max_intervals
        Work limits; ``converged`` is ``False`` if one stopped the search.
    rounding
        A bound on the error already present in ``coeffs`` (in the units of ``f``), e.g. from
        computing them; it is subtracted from the certificate.

    Notes
    -----
    The certificate includes a floating-point margin: one subdivision is a convex combination
    (error ≤ (n + 1) ε max|c|), so ``4 (depth + 2)(n + 2) ε max|c| + rounding`` is subtracted.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    g = _sqrt_pos if sqrt else _identity
    return _branch_and_bound(
        c, t0, t1, tol, g, threshold, max_depth, max_intervals, sqrt, rounding=rounding
    )


def maximum(
    coeffs: ArrayLike,
    t0: float = 0.0,
    t1: float = 1.0,
    *,
    tol: float = 1e-9,
    sqrt: bool = False,
    threshold: float | None = None,
    max_depth: int = 50,
    max_intervals: int = 200_000,
    rounding: float = 0.0,
) -> Enclosure:
    """Certified enclosure of ``max_{t ∈ [t0, t1]} f(t)``; see :func:`minimum`.

    ``upper`` is the certificate. With ``threshold``, stops once ``upper ≤ threshold``
    (proved) or ``lower > threshold`` (disproved).
    """
    c = -np.asarray(coeffs, dtype=np.float64)
    g = _neg_sqrt_neg if sqrt else _identity
    thr = None if threshold is None else -threshold
    return _branch_and_bound(
        c, t0, t1, tol, g, thr, max_depth, max_intervals, sqrt, negate=True, rounding=rounding
    )


def _branch_and_bound(
    c: FloatArray,
    t0: float,
    t1: float,
    tol: float,
    g: Callable[[FloatArray], FloatArray],
    threshold: float | None,
    max_depth: int,
    max_intervals: int,
    sqrt: bool,
    negate: bool = False,
    rounding: float = 0.0,
) -> Enclosure:
    """Minimise ``f`` (coefficients ``c``) with tolerance applied in the scale ``g``.

    ``g`` is non-decreasing. With ``negate`` the caller minimises ``−f`` and the enclosure is
    reported for ``max f`` (in the ``sqrt`` scale when asked).
    """
    if c.ndim != 1 or c.shape[0] < 1:
        raise ValueError(f"expected coefficients of shape (n + 1,), got {c.shape}")
    if not t1 > t0:
        raise ValueError(f"interval must have t1 > t0, got [{t0}, {t1}]")
    if not tol > 0.0:
        raise ValueError(f"tol must be > 0, got {tol}")
    if not np.all(np.isfinite(c)):
        raise ValueError("coefficients must be finite")
    n = c.shape[0] - 1
    sl, sr = subdivision_matrices(n)
    slt, srt = sl.T, sr.T
    margin_unit = 4.0 * (n + 2) * _EPS * float(np.max(np.abs(c)))
    if not rounding >= 0.0:
        raise ValueError(f"rounding must be >= 0, got {rounding}")

    active = c[None, :]
    starts = np.zeros(1)
    width = 1.0
    if c[0] <= c[n]:
        best, best_s = float(c[0]), 0.0
    else:
        best, best_s = float(c[n]), 1.0
    resolved_lb = math.inf
    depth = 0
    intervals = 1
    converged = True
    g_thr = None if threshold is None else threshold

    while True:
        lb = active.min(axis=1)
        g_best = float(g(np.array(best)))
        keep = g(lb) < g_best - tol
        if not keep.all():
            resolved_lb = min(resolved_lb, float(lb[~keep].min()))
            active, starts, lb = active[keep], starts[keep], lb[keep]
        lower = min(resolved_lb, float(lb.min())) if lb.size else resolved_lb
        if active.shape[0] == 0:
            break
        if g_thr is not None:
            if float(g(np.array(lower - margin_unit * (depth + 2) - rounding))) >= g_thr:
                break
            if g_best < g_thr:
                break
        if depth >= max_depth or 2 * active.shape[0] > max_intervals:
            converged = False
            break
        left = active @ slt
        right = active @ srt
        mids = left[:, n]
        k = int(np.argmin(mids))
        if mids[k] < best:
            best = float(mids[k])
            best_s = float(starts[k] + 0.5 * width)
        active = np.concatenate([left, right])
        starts = np.concatenate([starts, starts + 0.5 * width])
        width *= 0.5
        depth += 1
        intervals += active.shape[0]

    lower = min(lower, best) - margin_unit * (depth + 2) - rounding
    # the coefficients themselves bound f with no arithmetic: never report a looser bound
    lower = max(lower, float(c.min()) - rounding)
    upper = best
    t_s = t0 + best_s * (t1 - t0)
    if sqrt:
        lo, up = float(_sqrt_pos(np.array(lower))), float(_sqrt_pos(np.array(upper)))
    else:
        lo, up = lower, upper
    if negate:
        # we bounded min(−f) ∈ [lower, upper]  ⇒  max f ∈ [−upper, −lower]
        if sqrt:
            lo_f = float(np.sqrt(max(-upper, 0.0)))
            up_f = float(np.sqrt(max(-lower, 0.0)))
        else:
            lo_f, up_f = -upper, -lower
        return Enclosure(lo_f, up_f, t_s, converged, intervals)
    return Enclosure(lo, up, t_s, converged, intervals)
