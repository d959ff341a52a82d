"""Certified separation between trajectories and certified speed/acceleration limits.

For two Bézier curves ``p_i``, ``p_j`` on the same interval, the difference ``p_i − p_j`` is a
Bézier curve of degree ``N`` (the larger degree) and its squared norm
``f(t) = ‖p_i(t) − p_j(t)‖²`` is a Bernstein polynomial of degree ``2N`` whose coefficients
are computed exactly from the control points (:func:`tcpf_core.trajectories.bernstein.product`).
Branch and bound on ``f`` (:func:`tcpf_core.trajectories.bernstein.minimum`) then brackets the
minimum distance: the minimum of the Bernstein coefficients of each subinterval is a lower
bound (the certificate), the values at subinterval end points are upper bounds (attained
distances). Subdivision continues until the bracket is narrower than ``tol_m`` or, with
``early_exit``, until it decides ``min ≥ d`` or ``min < d``.

Sampling the distance can only *suggest* a minimum (it is an upper bound); only the Bernstein
lower bound certifies. The same machinery bounds ``max ‖ṗ‖`` and ``max ‖p̈‖`` for the speed and
acceleration limits (:func:`certify_limit`).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from tcpf_core.trajectories import bernstein
from tcpf_core.trajectories.bezier import BezierCurve
from tcpf_core.trajectories.trajectory import Trajectory

__all__ = [
    "LimitCertificate",
    "SeparationCertificate",
    "certify_fleet_separation",
    "certify_limit",
    "certify_separation",
]

Status = Literal["certified", "violated", "undecided"]


@dataclass(frozen=True)
class SeparationCertificate:
    """Bracket of ``min_t ‖p_i(t) − p_j(t)‖`` and the verdict against ``d_m``."""

    lower_m: float
    """Certified lower bound on the minimum distance, m (Bernstein coefficients)."""
    upper_m: float
    """A distance the curves actually reach, m: an upper bound on the minimum."""
    t_min_s: float
    """Time at which ``upper_m`` is reached (the minimum, within the bracket)."""
    d_m: float
    """The required separation the bracket is judged against, m."""
    status: Status
    """``certified``: lower_m ≥ d_m; ``violated``: upper_m < d_m; ``undecided``: neither
    (the bracket straddles d_m and reached its tolerance or work limit)."""
    intervals: int
    """Subintervals bounded by branch and bound (work done)."""
    vehicles: tuple[int, int] | None = None
    """The vehicle pair, when certified as part of a fleet."""

    @property
    def certified(self) -> bool:
        """Whether ``min_t ‖p_i − p_j‖ ≥ d_m`` is proved."""
        return self.status == "certified"


@dataclass(frozen=True)
class LimitCertificate:
    """Bracket of ``max_t ‖c(t)‖`` for a derivative curve and the verdict against a limit."""

    lower: float
    """A norm the curve actually reaches (at ``t_max_s``): a lower bound on the maximum."""
    upper: float
    """Certified upper bound on the maximum norm (Bernstein coefficients)."""
    t_max_s: float
    """Time at which ``lower`` is reached."""
    limit: float
    """The limit the bracket is judged against."""
    status: Status
    """``certified``: upper ≤ limit; ``violated``: lower > limit; ``undecided``: neither."""
    intervals: int
    """Subintervals bounded by branch and bound (work done)."""

    @property
    def certified(self) -> bool:
        """Whether ``max_t ‖c(t)‖ ≤ limit`` is proved."""
        return self.status == "certified"


def _curve(x: BezierCurve | Trajectory) -> BezierCurve:
    return x.curve if isinstance(x, Trajectory) else x


def certify_separation(
    a: BezierCurve | Trajectory,
    b: BezierCurve | Trajectory,
    d_m: float,
    *,
    tol_m: float = 1e-3,
    early_exit: bool = False,
) -> SeparationCertificate:
    """Prove (or refute) ``min_t ‖a(t) − b(t)‖ ≥ d_m`` over the curves' common interval.

    Parameters
    ----------
    a, b
        Curves (or trajectories) on the same time interval.
    d_m
        Required separation, m (``≥ 0``).
    tol_m
        Width of the bracket ``[lower_m, upper_m]`` to reach, m.
    early_exit
        Stop as soon as the verdict is decided, leaving a possibly wider bracket (faster; the
        planner uses it). Without it the bracket is always refined to ``tol_m``.

    Returns
    -------
    SeparationCertificate
        ``lower_m ≤ min distance ≤ upper_m``; ``upper_m − lower_m ≤ tol_m`` unless
        ``early_exit`` decided first or a work limit stopped the search.
    """
    if not d_m >= 0.0:
        raise ValueError(f"d_m must be >= 0, got {d_m}")
    ca, cb = _curve(a), _curve(b)
    diff = ca - cb
    f = diff.squared_norm_coefficients()
    enc = bernstein.minimum(
        f,
        diff.t0_s,
        diff.t1_s,
        tol=tol_m,
        sqrt=True,
        threshold=d_m if early_exit else None,
        rounding=bernstein.squared_norm_rounding(diff.control_points),
    )
    if enc.lower >= d_m:
        status: Status = "certified"
    elif enc.upper < d_m:
        status = "violated"
    else:
        status = "undecided"
    return SeparationCertificate(enc.lower, enc.upper, enc.t_s, float(d_m), status, enc.intervals)


def certify_fleet_separation(
    trajectories: Mapping[int, BezierCurve | Trajectory],
    d_m: float,
    *,
    tol_m: float = 1e-3,
    early_exit: bool = False,
) -> tuple[SeparationCertificate, ...]:
    """:func:`certify_separation` for every pair ``(i, j)``, ``i`` before ``j`` in mapping order.

    Each certificate carries ``vehicles = (i, j)``.
    """
    out = []
    for (i, a), (j, b) in itertools.combinations(trajectories.items(), 2):
        c = certify_separation(a, b, d_m, tol_m=tol_m, early_exit=early_exit)
        out.append(
            SeparationCertificate(
                c.lower_m, c.upper_m, c.t_min_s, c.d_m, c.status, c.intervals, (i, j)
            )
        )
    return tuple(out)


def certify_limit(
    curve: BezierCurve,
    limit: float,
    *,
    tol: float = 1e-3,
    early_exit: bool = False,
) -> LimitCertificate:
    """Prove (or refute) ``max_t ‖curve(t)‖ ≤ limit``.

    Pass ``trajectory.derivative_curve(1)`` for the speed limit and ``derivative_curve(2)`` for
    the acceleration limit. ``tol`` is the bracket width to reach, in the curve's unit.
    """
    if not limit >= 0.0:
        raise ValueError(f"limit must be >= 0, got {limit}")
    enc = bernstein.maximum(
        curve.squared_norm_coefficients(),
        curve.t0_s,
        curve.t1_s,
        tol=tol,
        sqrt=True,
        threshold=limit if early_exit else None,
        rounding=bernstein.squared_norm_rounding(curve.control_points),
    )
    if enc.upper <= limit:
        status: Status = "certified"
    elif enc.lower > limit:
        status = "violated"
    else:
        status = "undecided"
    return LimitCertificate(enc.lower, enc.upper, enc.t_s, float(limit), status, enc.intervals)
