"""Desired trajectories p_d(t_d) for the path-following controller and the coordination law.

A :class:`Trajectory` is a Bézier curve in the scenario ENU frame (x east, y north, z up, m)
on ``t_d ∈ [0, t_f]``, with its velocity, acceleration and jerk curves precomputed. The
controller evaluates p_d, ṗ_d and p̈_d at the vehicle's virtual time γ every step
(:meth:`Trajectory.state`); the coordination law needs ṗ_d(γ) for ᾱ.

**Outside [0, t_f]** (γ < 0 before the start, γ > t_f once the mission is over, as when the
paper's run slows γ̇_d after 15.3 s and γ keeps going): the position holds the nearer end point,
``p_d(t) = p_d(clip(t, 0, t_f))``, and velocity, acceleration and jerk are zero. On the closed
interval ``[0, t_f]`` they are the curve's derivatives (one-sided at the ends), so with
rest-to-rest trajectories (zero end velocities, the paper's case) the velocity is continuous at
``t_f``; a trajectory with a non-zero end velocity has a velocity step there, by definition.

:class:`FleetTrajectories` evaluates several trajectories at once, each vehicle at its own γ,
as the lockstep harness does every step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tcpf_core.trajectories import bernstein
from tcpf_core.trajectories.bezier import BezierCurve
from tcpf_core.trajectories.config import TrajectoryConfig

__all__ = ["DesiredState", "FleetState", "FleetTrajectories", "Trajectory", "horner_bernstein3"]

FloatArray = NDArray[np.float64]

Vec3 = tuple[float, float, float]

_HornerTable = tuple[tuple[Vec3, ...], tuple[Vec3, ...]]
"""(C(n,k)·P_k for k = 0..n, the same reversed) as Python floats: :func:`horner_bernstein3`."""


@dataclass(frozen=True, slots=True)
class DesiredState:
    """p_d, ṗ_d and p̈_d of one vehicle at one virtual time (ENU)."""

    position_enu_m: FloatArray
    """p_d(t_d), shape (3,), m."""
    velocity_enu_m_s: FloatArray
    """ṗ_d(t_d), shape (3,), m/s (zero outside [0, t_f])."""
    acceleration_enu_m_s2: FloatArray
    """p̈_d(t_d), shape (3,), m/s² (zero outside [0, t_f])."""


@dataclass(frozen=True, slots=True)
class FleetState:
    """p_d, ṗ_d and p̈_d of every vehicle of a fleet, one row per vehicle (ENU)."""

    position_enu_m: FloatArray
    """Shape (n, 3), m."""
    velocity_enu_m_s: FloatArray
    """Shape (n, 3), m/s."""
    acceleration_enu_m_s2: FloatArray
    """Shape (n, 3), m/s²."""


def _stacked_derivatives(curve: BezierCurve, degree: int) -> FloatArray:
    """Control points of p, ṗ, p̈ elevated to ``degree``: shape (degree + 1, 9)."""
    cols = []
    for order in range(3):
        d = curve.derivative(order) if order else curve
        cols.append(d.to_degree(degree).control_points)
    return np.ascontiguousarray(np.concatenate(cols, axis=1))


def _horner_table(control_points: FloatArray) -> _HornerTable:
    """The table of :func:`horner_bernstein3` for control points of shape (n + 1, 3)."""
    n = control_points.shape[0] - 1
    rows = tuple(
        (
            math.comb(n, k) * float(control_points[k, 0]),
            math.comb(n, k) * float(control_points[k, 1]),
            math.comb(n, k) * float(control_points[k, 2]),
        )
        for k in range(n + 1)
    )
    return rows, rows[::-1]


def horner_bernstein3(table: _HornerTable, s: float) -> Vec3:
    """Σ_k C(n,k)·P_k·s^k·(1 − s)^(n−k) at one parameter ``s``, on Python floats (no numpy).

    The scalar fast path of :func:`~tcpf_core.trajectories.bernstein.evaluate` for a curve in
    R³ (tested against it in ``tests/trajectories/test_scalar_evaluation.py``): Horner's rule
    in u = s/(1 − s) times (1 − s)^n for s ≤ 1/2, in u = (1 − s)/s times s^n above, so that
    |u| ≤ 1 and the evaluation is as well conditioned as the Bernstein form (the split
    Volk–Schumaker scheme). ``s = 0`` and ``s = 1`` give the end control points exactly.

    Parameters
    ----------
    table
        ``(rows, reversed rows)`` with ``rows[k] = C(n, k)·P_k`` (:func:`_horner_table`).
    s
        The normalised parameter.
    """
    rows, rows_rev = table
    if s <= 0.5:
        r = 1.0 - s
        u, w, it = s / r, r ** (len(rows) - 1), rows_rev
    else:
        u, w, it = (1.0 - s) / s, s ** (len(rows) - 1), rows
    x = y = z = 0.0
    for cx, cy, cz in it:
        x = x * u + cx
        y = y * u + cy
        z = z * u + cz
    return (x * w, y * w, z * w)


_ZERO3: Vec3 = (0.0, 0.0, 0.0)


class Trajectory:
    """A desired trajectory p_d: [0, t_f] → R³ (ENU, m), a Bézier curve of any degree.

    Parameters
    ----------
    curve
        A :class:`BezierCurve` in R³ on ``[0, t_f]``.

    Notes
    -----
    Evaluation accepts a float (→ shape ``(3,)``) or an array of instants (→ shape
    ``t.shape + (3,)``). Outside ``[0, t_f]`` the position holds the end point and the
    derivatives are zero (module docstring). NaN instants give NaN.
    """

    __slots__ = (
        "_binom",
        "_curve",
        "_derivs",
        "_ends",
        "_horner",
        "_idx",
        "_idx_rev",
        "_stacked",
        "_t_f",
    )

    def __init__(self, curve: BezierCurve) -> None:
        if curve.dim != 3:
            raise ValueError(f"a trajectory lives in R³ (ENU), got a curve in R^{curve.dim}")
        if curve.t0_s != 0.0:
            raise ValueError(f"a trajectory is defined on [0, t_f], got [{curve.t0_s}, ...]")
        self._curve = curve
        self._t_f = curve.t1_s
        self._derivs = tuple(curve.derivative(k) for k in (1, 2, 3))
        n = curve.degree
        self._stacked = _stacked_derivatives(curve, n)
        self._binom = bernstein.binomials(n)
        self._idx = np.arange(n + 1, dtype=np.float64)
        self._idx_rev = self._idx[::-1].copy()
        # Scalar path (state_floats): p, ṗ, p̈ at their own degrees n, n − 1, n − 2.
        self._horner = (
            _horner_table(curve.control_points),
            _horner_table(self._derivs[0].control_points),
            _horner_table(self._derivs[1].control_points),
        )
        cp = curve.control_points
        self._ends: tuple[Vec3, Vec3] = (
            (float(cp[0, 0]), float(cp[0, 1]), float(cp[0, 2])),
            (float(cp[-1, 0]), float(cp[-1, 1]), float(cp[-1, 2])),
        )

    @classmethod
    def from_config(cls, cfg: TrajectoryConfig, t_f_s: float) -> Trajectory:
        """The trajectory of a scenario's ``[[trajectories]]`` table on ``[0, t_f_s]``."""
        if cfg.kind != "bezier":
            raise ValueError(f"unsupported trajectory kind {cfg.kind!r}")
        return cls(BezierCurve(np.array(cfg.control_points_enu_m, dtype=np.float64), 0.0, t_f_s))

    @classmethod
    def from_control_points(cls, control_points_enu_m: ArrayLike, t_f_s: float) -> Trajectory:
        """A trajectory from an ``(n + 1, 3)`` array of ENU control points on ``[0, t_f_s]``."""
        return cls(BezierCurve(np.asarray(control_points_enu_m, dtype=np.float64), 0.0, t_f_s))

    # ------------------------------------------------------------------------ properties

    @property
    def curve(self) -> BezierCurve:
        """The position curve."""
        return self._curve

    @property
    def t_f_s(self) -> float:
        """Mission duration t_f, s."""
        return self._t_f

    @property
    def degree(self) -> int:
        """Degree of the position curve."""
        return self._curve.degree

    @property
    def control_points_enu_m(self) -> FloatArray:
        """Control points, shape (degree + 1, 3), read-only."""
        return self._curve.control_points

    def derivative_curve(self, order: int) -> BezierCurve:
        """The Bézier curve of the ``order``-th derivative (1 velocity, 2 acceleration, 3 jerk;
        0 the position), valid on [0, t_f]."""
        if order == 0:
            return self._curve
        if 1 <= order <= 3:
            return self._derivs[order - 1]
        return self._curve.derivative(order)

    # ------------------------------------------------------------------------ evaluation

    def position(self, t_d: ArrayLike) -> FloatArray:
        """p_d(t_d), m; holds p_d(0) before 0 and p_d(t_f) after t_f."""
        t = np.asarray(t_d, dtype=np.float64)
        return self._curve(np.minimum(np.maximum(t, 0.0), self._t_f))

    def velocity(self, t_d: ArrayLike) -> FloatArray:
        """ṗ_d(t_d), m/s; zero outside [0, t_f]."""
        return self._derivative_at(1, t_d)

    def acceleration(self, t_d: ArrayLike) -> FloatArray:
        """p̈_d(t_d), m/s²; zero outside [0, t_f]."""
        return self._derivative_at(2, t_d)

    def jerk(self, t_d: ArrayLike) -> FloatArray:
        """Jerk d³p_d/dt³ at t_d, m/s³; zero outside [0, t_f]."""
        return self._derivative_at(3, t_d)

    def _derivative_at(self, order: int, t_d: ArrayLike) -> FloatArray:
        t = np.asarray(t_d, dtype=np.float64)
        inside = (t >= 0.0) & (t <= self._t_f)
        value = self._derivs[order - 1](np.minimum(np.maximum(t, 0.0), self._t_f))
        if t.ndim == 0:
            return value if bool(inside) else np.zeros(3)
        return np.where(inside[..., None], value, 0.0)

    def state(self, t_d: float) -> DesiredState:
        """p_d, ṗ_d, p̈_d at one virtual time, in one evaluation (the controller's call).

        One Bernstein basis of the position's degree is computed and applied to the
        precomputed (degree-elevated) control points of p, ṗ and p̈: a 9-column product.
        """
        t = float(t_d)
        if t < 0.0 or t > self._t_f:
            p = self._stacked[0 if t < 0.0 else -1, 0:3].copy()
            return DesiredState(p, np.zeros(3), np.zeros(3))
        s = t / self._t_f
        b = self._binom * np.power(s, self._idx) * np.power(1.0 - s, self._idx_rev)
        out = b @ self._stacked
        return DesiredState(out[0:3], out[3:6], out[6:9])

    def state_floats(self, t_d: float) -> tuple[Vec3, Vec3, Vec3]:
        """(p_d, ṗ_d, p̈_d) at one virtual time as tuples of Python floats: the agent's call.

        The same values as :meth:`state` (to rounding, ~1e-13 m; tested against it) with the
        same rules outside [0, t_f], in about a third of its time: :func:`horner_bernstein3` on
        each curve at its own degree instead of small-array numpy calls.
        """
        t = float(t_d)
        if t < 0.0 or t > self._t_f:
            return self._ends[0 if t < 0.0 else 1], _ZERO3, _ZERO3
        s = t / self._t_f
        hp, hv, ha = self._horner
        return horner_bernstein3(hp, s), horner_bernstein3(hv, s), horner_bernstein3(ha, s)

    def length_m(self, tol_m: float = 1e-6) -> float:
        """Arc length of the path, m (adaptive quadrature to ``tol_m``)."""
        return self._curve.arc_length(tol_m).length_m

    def __repr__(self) -> str:
        return f"Trajectory(degree={self.degree}, t_f_s={self._t_f})"


class FleetTrajectories:
    """The trajectories of a fleet, evaluated together (one row per vehicle).

    All trajectories must share ``t_f`` (the mission's); they are elevated to a common degree
    so one basis evaluation serves every vehicle.

    Parameters
    ----------
    trajectories
        ``{vehicle_id: Trajectory}``; rows follow the mapping's order.
    """

    __slots__ = (
        "_binom",
        "_degree",
        "_ids",
        "_idx",
        "_idx_rev",
        "_positions_t",
        "_stacked",
        "_t_f",
        "_trajs",
    )

    def __init__(self, trajectories: Mapping[int, Trajectory]) -> None:
        if not trajectories:
            raise ValueError("a fleet needs at least one trajectory")
        t_fs = {tr.t_f_s for tr in trajectories.values()}
        if len(t_fs) != 1:
            raise ValueError(f"trajectories of a fleet must share t_f, got {sorted(t_fs)}")
        self._ids = tuple(trajectories)
        self._trajs = tuple(trajectories.values())
        self._t_f = t_fs.pop()
        n = max(tr.degree for tr in self._trajs)
        self._degree = n
        self._stacked = np.stack([_stacked_derivatives(tr.curve, n) for tr in self._trajs])
        self._positions_t = np.ascontiguousarray(
            self._stacked[:, :, 0:3].transpose(0, 2, 1).reshape(-1, n + 1)
        )
        self._binom = bernstein.binomials(n)
        self._idx = np.arange(n + 1, dtype=np.float64)
        self._idx_rev = self._idx[::-1].copy()

    @classmethod
    def from_scenario_configs(
        cls, configs: Iterable[TrajectoryConfig], t_f_s: float
    ) -> FleetTrajectories:
        """From a scenario's ``trajectories`` tuple and ``mission.t_f_s``."""
        return cls({c.vehicle: Trajectory.from_config(c, t_f_s) for c in configs})

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        """Vehicle ids, in row order."""
        return self._ids

    @property
    def t_f_s(self) -> float:
        """The common mission duration, s."""
        return self._t_f

    def __getitem__(self, vehicle_id: int) -> Trajectory:
        try:
            return self._trajs[self._ids.index(vehicle_id)]
        except ValueError:
            raise KeyError(f"no trajectory for vehicle {vehicle_id}; have {self._ids}") from None

    def __len__(self) -> int:
        return len(self._ids)

    def states(self, t_d: ArrayLike) -> FleetState:
        """p_d, ṗ_d, p̈_d of every vehicle, vehicle k at its own virtual time ``t_d[k]``.

        ``t_d`` has shape (n,) (or is a scalar, shared). Outside [0, t_f] the same rules as
        :class:`Trajectory` apply per vehicle.
        """
        t = np.asarray(t_d, dtype=np.float64)
        if t.shape != (len(self._ids),):
            if t.ndim != 0:
                raise ValueError(f"expected {len(self._ids)} virtual times, got shape {t.shape}")
            t = np.full(len(self._ids), float(t))
        s = np.minimum(np.maximum(t * (1.0 / self._t_f), 0.0), 1.0)[:, None]
        b = self._binom * np.power(s, self._idx) * np.power(1.0 - s, self._idx_rev)
        out = (b[:, None, :] @ self._stacked)[:, 0, :]
        outside = (t < 0.0) | (t > self._t_f)
        if outside.any():
            out[outside, 3:] = 0.0
        return FleetState(out[:, 0:3], out[:, 3:6], out[:, 6:9])

    def positions(self, t_d: ArrayLike) -> FloatArray:
        """Positions of every vehicle at common instants: shape ``t.shape + (n, 3)``.

        Positions hold the end points outside [0, t_f].
        """
        t = np.asarray(t_d, dtype=np.float64)
        s = np.minimum(np.maximum(t * (1.0 / self._t_f), 0.0), 1.0)
        rows = bernstein.basis_rows(self._degree, s.reshape(-1))  # (N+1, k)
        pos = self._positions_t  # (n·3, N+1)
        return (pos @ rows).T.reshape((*t.shape, len(self._ids), 3))
