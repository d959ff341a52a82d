"""Bézier curves of any degree in Rᵈ over a time interval ``[t0_s, t1_s]``.

A :class:`BezierCurve` is the polynomial ``c(t) = Σ_k P_k B_k^n((t − t0)/(t1 − t0))`` with
control points ``P`` of shape ``(n + 1, dim)``. Its derivatives are Bézier curves of lower
degree on the same interval (control points ``n ΔP / (t1 − t0)``), de Casteljau splits it into
two curves on adjacent intervals, degree elevation rewrites it with more control points, and
the convex hull of the control points contains it, which gives bounds that subdivision
refines (:meth:`BezierCurve.coordinate_bounds`, :meth:`BezierCurve.norm_bounds`).

Evaluation outside ``[t0_s, t1_s]`` evaluates the polynomial's extension; the hold-the-end-point
semantics that controllers need live in :class:`tcpf_core.trajectories.trajectory.Trajectory`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tcpf_core.trajectories import bernstein
from tcpf_core.trajectories.bernstein import Enclosure

__all__ = ["ArcLength", "BezierCurve"]

FloatArray = NDArray[np.float64]

# Arc length: 5- and 10-point Gauss–Legendre rules on each subinterval; their difference is the
# local error estimate.
_GL5 = np.polynomial.legendre.leggauss(5)
_GL10 = np.polynomial.legendre.leggauss(10)


@dataclass(frozen=True)
class ArcLength:
    """Arc length of a curve by adaptive Gauss–Legendre quadrature."""

    length_m: float
    """The arc length ∫‖c'(t)‖ dt, in the curve's length unit (m for trajectories)."""
    error_estimate_m: float
    """Sum over subintervals of |Q10 − Q5| (the 10-point result is returned)."""
    subintervals: int
    """Number of subintervals of the final partition."""


@dataclass(frozen=True, eq=False)
class BezierCurve:
    """A Bézier curve ``c: [t0_s, t1_s] → Rᵈ`` given by its control points.

    Parameters
    ----------
    control_points
        Shape ``(n + 1, dim)``; ``n ≥ 0`` is the degree. Copied and made read-only.
    t0_s, t1_s
        The time interval, ``t1_s > t0_s``.
    """

    control_points: FloatArray
    """Control points, shape ``(degree + 1, dim)``, read-only."""
    t0_s: float = 0.0
    """Start of the time interval, s."""
    t1_s: float = 1.0
    """End of the time interval, s."""
    _hull: tuple[FloatArray, FloatArray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        p = np.array(self.control_points, dtype=np.float64)
        if p.ndim == 1:
            raise ValueError(
                "control_points must have shape (n + 1, dim); for a scalar curve use (n + 1, 1)"
            )
        if p.ndim != 2 or p.shape[0] < 1 or p.shape[1] < 1:
            raise ValueError(f"control_points must have shape (n + 1, dim), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("control_points must be finite")
        t0, t1 = float(self.t0_s), float(self.t1_s)
        if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
            raise ValueError(f"time interval must be finite with t1_s > t0_s, got [{t0}, {t1}]")
        p.setflags(write=False)
        object.__setattr__(self, "control_points", p)
        object.__setattr__(self, "t0_s", t0)
        object.__setattr__(self, "t1_s", t1)
        lo, hi = p.min(axis=0), p.max(axis=0)
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "_hull", (lo, hi))

    # ------------------------------------------------------------------------ properties

    @property
    def degree(self) -> int:
        """Polynomial degree n (number of control points minus one)."""
        return self.control_points.shape[0] - 1

    @property
    def dim(self) -> int:
        """Dimension of the space the curve lives in."""
        return self.control_points.shape[1]

    @property
    def duration_s(self) -> float:
        """``t1_s − t0_s``."""
        return self.t1_s - self.t0_s

    def parameter(self, t_s: ArrayLike) -> FloatArray:
        """The normalised parameter ``s = (t − t0) / (t1 − t0)`` (not clipped)."""
        return (np.asarray(t_s, dtype=np.float64) - self.t0_s) / self.duration_s

    # ------------------------------------------------------------------------ evaluation

    def __call__(self, t_s: ArrayLike) -> FloatArray:
        """Points at times ``t_s``: shape ``(dim,)`` for a scalar, ``t.shape + (dim,)`` else."""
        return bernstein.evaluate(self.control_points, self.parameter(t_s))

    def evaluate_de_casteljau(self, t_s: ArrayLike) -> FloatArray:
        """Same as calling the curve, by de Casteljau's algorithm (O(n²) per point).

        Slower than the basis-matrix evaluation, numerically the most robust; it is the
        independent reference used by tests and benchmarks.
        """
        s = np.atleast_1d(self.parameter(t_s))
        shape = s.shape
        s = s.reshape(-1, 1, 1)
        work = np.broadcast_to(self.control_points, (s.shape[0], *self.control_points.shape))
        work = work.copy()
        for r in range(self.degree, 0, -1):
            work = (1.0 - s) * work[:, :r] + s * work[:, 1 : r + 1]
        out = work[:, 0, :].reshape((*shape, self.dim))
        return out.reshape(self.dim) if np.ndim(t_s) == 0 else out

    # --------------------------------------------------------------------- constructions

    def derivative(self, order: int = 1) -> BezierCurve:
        """The ``order``-th time derivative, a Bézier curve of degree ``max(n − order, 0)``."""
        q = bernstein.derivative(self.control_points, order, self.duration_s)
        return BezierCurve(q, self.t0_s, self.t1_s)

    def split(self, t_s: float) -> tuple[BezierCurve, BezierCurve]:
        """De Casteljau split at ``t_s ∈ (t0_s, t1_s)`` into curves on ``[t0, t]`` and
        ``[t, t1]`` that together trace exactly this curve."""
        t = float(t_s)
        if not self.t0_s < t < self.t1_s:
            raise ValueError(f"split time {t} must lie inside ({self.t0_s}, {self.t1_s})")
        left, right = bernstein.split(self.control_points, (t - self.t0_s) / self.duration_s)
        return BezierCurve(left, self.t0_s, t), BezierCurve(right, t, self.t1_s)

    def restrict(self, ta_s: float, tb_s: float) -> BezierCurve:
        """The same polynomial as a Bézier curve on ``[ta_s, tb_s]`` (any sub- or super-interval).

        Computed by two de Casteljau steps (which also extrapolate for parameters outside
        ``[0, 1]``).
        """
        ta, tb = float(ta_s), float(tb_s)
        if not tb > ta:
            raise ValueError(f"interval must have tb_s > ta_s, got [{ta}, {tb}]")
        sa = (ta - self.t0_s) / self.duration_s
        sb = (tb - self.t0_s) / self.duration_s
        if sa != 1.0:
            # the part on [sa, ...) re-parametrised over [0, 1], then cut at the image of sb
            _, tail = bernstein.split(self.control_points, sa)
            piece, _ = bernstein.split(tail, (sb - sa) / (1.0 - sa))
        else:
            # the part on [0, sb], then cut at the image of sa (sb > sa = 1 > 0)
            head, _ = bernstein.split(self.control_points, sb)
            _, piece = bernstein.split(head, sa / sb)
        return BezierCurve(piece, ta, tb)

    def elevate(self, times: int = 1) -> BezierCurve:
        """The same curve with ``times`` more control points (degree ``n + times``)."""
        return BezierCurve(bernstein.elevate(self.control_points, times), self.t0_s, self.t1_s)

    def to_degree(self, degree: int) -> BezierCurve:
        """This curve elevated to ``degree`` (which must be ≥ the current degree)."""
        if degree < self.degree:
            raise ValueError(f"cannot lower the degree from {self.degree} to {degree} exactly")
        return self if degree == self.degree else self.elevate(degree - self.degree)

    def __sub__(self, other: BezierCurve) -> BezierCurve:
        """Point-wise difference ``self(t) − other(t)`` (same interval; degrees are matched)."""
        if not isinstance(other, BezierCurve):
            return NotImplemented
        if (self.t0_s, self.t1_s) != (other.t0_s, other.t1_s):
            raise ValueError(
                f"curves are on different intervals: [{self.t0_s}, {self.t1_s}] and "
                f"[{other.t0_s}, {other.t1_s}]"
            )
        if self.dim != other.dim:
            raise ValueError(f"curves have different dimensions: {self.dim} and {other.dim}")
        n = max(self.degree, other.degree)
        diff = self.to_degree(n).control_points - other.to_degree(n).control_points
        return BezierCurve(diff, self.t0_s, self.t1_s)

    # ------------------------------------------------------------------------ bounds

    def hull_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Axis-aligned box of the control points: ``(lower, upper)``, each shape ``(dim,)``.

        The curve lies in the convex hull of its control points, hence in this box.
        """
        return self._hull

    def coordinate_bounds(self, tol: float = 1e-6) -> tuple[FloatArray, FloatArray]:
        """Box ``(lower, upper)`` that contains the curve and exceeds the tightest box by at
        most ``tol`` per side (Bernstein branch and bound on each coordinate)."""
        lo = np.empty(self.dim)
        hi = np.empty(self.dim)
        for a in range(self.dim):
            col = self.control_points[:, a]
            lo[a] = bernstein.minimum(col, self.t0_s, self.t1_s, tol=tol).lower
            hi[a] = bernstein.maximum(col, self.t0_s, self.t1_s, tol=tol).upper
        return lo, hi

    def squared_norm_coefficients(self) -> FloatArray:
        """Bernstein coefficients (degree ``2n``) of ``‖c(t)‖²`` on this curve's interval."""
        return bernstein.squared_norm(self.control_points)

    def norm_bounds(self, tol: float = 1e-6, *, threshold: float | None = None) -> Enclosure:
        """Certified enclosure of ``max_t ‖c(t)‖`` (``upper`` is the certificate).

        ``tol`` applies to the norm. With ``threshold``, stops as soon as the maximum is proved
        ``≤ threshold`` or shown to exceed it.
        """
        return bernstein.maximum(
            self.squared_norm_coefficients(),
            self.t0_s,
            self.t1_s,
            tol=tol,
            sqrt=True,
            threshold=threshold,
            rounding=bernstein.squared_norm_rounding(self.control_points),
        )

    # ----------------------------------------------------------------------- geometry

    def arc_length(self, tol: float = 1e-9, *, max_subintervals: int = 4096) -> ArcLength:
        """Arc length ``∫ ‖c'(t)‖ dt`` by adaptive Gauss–Legendre quadrature.

        Each subinterval is integrated with 5- and 10-point rules; subintervals whose
        difference exceeds their share of ``tol`` (proportional to their width) are bisected.
        Stops when the summed difference is ≤ ``tol`` (absolute, curve units) or when
        ``max_subintervals`` is reached (then ``error_estimate_m > tol`` tells).
        """
        if not tol > 0.0:
            raise ValueError(f"tol must be > 0, got {tol}")
        if self.degree == 0:
            return ArcLength(0.0, 0.0, 1)
        vel = bernstein.derivative(self.control_points, 1, 1.0)  # d/ds; length is invariant
        x5, w5 = _GL5
        x10, w10 = _GL10
        a = np.array([0.0])
        b = np.array([1.0])
        done_len = 0.0
        done_err = 0.0
        done_n = 0
        while True:
            half = 0.5 * (b - a)
            mid = 0.5 * (a + b)
            s5 = mid[:, None] + half[:, None] * x5[None, :]
            s10 = mid[:, None] + half[:, None] * x10[None, :]
            sp5 = np.linalg.norm(bernstein.evaluate(vel, s5), axis=-1)
            sp10 = np.linalg.norm(bernstein.evaluate(vel, s10), axis=-1)
            q5 = half * (sp5 @ w5)
            q10 = half * (sp10 @ w10)
            err = np.abs(q10 - q5)
            ok = err <= tol * (b - a)
            total_n = done_n + a.size + int((~ok).sum())
            if ok.all() or total_n > max_subintervals:
                done_len += float(q10.sum())
                done_err += float(err.sum())
                done_n += a.size
                break
            done_len += float(q10[ok].sum())
            done_err += float(err[ok].sum())
            done_n += int(ok.sum())
            a_bad, b_bad = a[~ok], b[~ok]
            m_bad = 0.5 * (a_bad + b_bad)
            a = np.concatenate([a_bad, m_bad])
            b = np.concatenate([m_bad, b_bad])
        return ArcLength(done_len, done_err, done_n)
