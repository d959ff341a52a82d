"""The coordination core: the paper's law, its error state, the γ̇_d profile, a fleet integrator.

The law (paper eq. dyn1), for vehicle i with neighbours N_i(t):

    γ̈_i = −b(γ̇_i − γ̇_d) − a Σ_{j∈N_i} (γ_i − γ_j) + ᾱ_i,
    ᾱ_i = ṗ_d,i(γ_i)ᵀ e_PF,i / (‖ṗ_d,i(γ_i)‖ + ε),   e_PF,i = p_i − p_d,i(γ_i).

:func:`coordination_accel` is the law as one pure function of the coupling Σ_j(γ_i − γ_j);
the agent of one vehicle feeds it :func:`coupling_from_neighbours`, the fleet-level integrator
feeds it ``L @ γ``, so both run the same formula (broadcasting over vehicles).
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from functools import cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tcpf_core.config import FieldError
from tcpf_core.topology import Schedule

__all__ = [
    "FleetRun",
    "Gains",
    "PaceProfile",
    "alpha_bar",
    "alpha_bar_vec3",
    "coordination_accel",
    "coupling_from_neighbours",
    "diam",
    "integrate_fleet",
    "q_matrix",
    "xi_tc",
]


@dataclass(frozen=True)
class Gains:
    """Gains of the coordination law γ̈ = −b(γ̇ − γ̇_d) − aΣ(γ_i − γ_j) + ᾱ."""

    a: float
    """Coupling gain a on Σ_j (γ_i − γ_j), 1/s²; 0 disables coordination."""
    b: float
    """Damping gain b on (γ̇_i − γ̇_d), 1/s; must be > 0."""
    epsilon_m_s: float
    """ε in ᾱ = ṗ_dᵀ e_PF / (‖ṗ_d‖ + ε), m/s; must be > 0."""

    def __post_init__(self) -> None:
        if not self.a >= 0.0:
            raise FieldError("a", f"must be >= 0 (got {self.a})")
        if not self.b > 0.0:
            raise FieldError("b", f"must be > 0 (got {self.b})")
        if not self.epsilon_m_s > 0.0:
            raise FieldError("epsilon_m_s", f"must be > 0 (got {self.epsilon_m_s})")


# ------------------------------------------------------------------------------------ Q, ξ


@cache
def _q_matrix(n: int) -> NDArray:
    if n < 2:
        raise ValueError(f"Q_n is defined for n >= 2, got {n}")
    if n == 2:
        return np.array([[1.0, -1.0]]) / math.sqrt(2.0)
    Q = np.zeros((n - 1, n))
    Q[0, 0] = math.sqrt((n - 1) / n)
    Q[0, 1:] = -1.0 / math.sqrt(n * (n - 1))
    Q[1:, 1:] = _q_matrix(n - 1)
    Q.setflags(write=False)
    return Q


def q_matrix(n: int) -> NDArray:
    """Q_n ∈ R^{(n−1)×n} by the paper's recursion: Q1 = 0, QQᵀ = I, QᵀQ = I − 11ᵀ/n."""
    return _q_matrix(n).copy()


def xi_tc(gamma: ArrayLike, gamma_dot: ArrayLike, gamma_dot_d: float) -> NDArray:
    """Coordination error ξ_TC = [Qγ; γ̇ − γ̇_d 1] ∈ R^{2n−1}."""
    g = np.asarray(gamma, dtype=float)
    gd = np.asarray(gamma_dot, dtype=float)
    return np.concatenate([_q_matrix(g.size) @ g, gd - gamma_dot_d])


def diam(x: ArrayLike) -> float:
    """diam(x) = max_i x_i − min_i x_i."""
    a = np.asarray(x, dtype=float)
    return float(a.max() - a.min())


# ------------------------------------------------------------------------------------ the law


def alpha_bar(pd_dot: ArrayLike, e_pf: ArrayLike, epsilon_m_s: float) -> NDArray | float:
    """ᾱ = ṗ_dᵀ e_PF / (‖ṗ_d‖ + ε), over the last axis (one vehicle: shape (3,))."""
    if len(pd_dot) == 3 and np.ndim(pd_dot) == 1:  # one vehicle: plain floats, 10× cheaper
        v0, v1, v2 = (float(x) for x in pd_dot)
        e0, e1, e2 = (float(x) for x in e_pf)
        return alpha_bar_vec3((v0, v1, v2), (e0, e1, e2), epsilon_m_s)
    v = np.asarray(pd_dot, dtype=float)
    e = np.asarray(e_pf, dtype=float)
    out = np.sum(v * e, axis=-1) / (np.linalg.norm(v, axis=-1) + epsilon_m_s)
    return float(out) if out.ndim == 0 else out


def alpha_bar_vec3(
    pd_dot: tuple[float, float, float], e_pf: tuple[float, float, float], epsilon_m_s: float
) -> float:
    """ᾱ of one vehicle from Python floats (the agent's call every tick; no numpy at all).

    The one-vehicle case of :func:`alpha_bar`, which delegates here.
    """
    v0, v1, v2 = pd_dot
    e0, e1, e2 = e_pf
    return (v0 * e0 + v1 * e1 + v2 * e2) / (math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) + epsilon_m_s)


def coupling_from_neighbours(gamma_i: float, neighbour_gammas: Sequence[float]) -> float:
    """Σ_{j∈N_i} (γ_i − γ_j) from the neighbours' latest γ_j."""
    return float(sum(gamma_i - g for g in neighbour_gammas))


def coordination_accel(gamma_dot, coupling, gamma_dot_d: float, alpha, gains: Gains):
    """γ̈ = −b(γ̇ − γ̇_d) − a·coupling + ᾱ.

    Floats for one vehicle (the agent), arrays of shape (n,) for a fleet (the integrators);
    ``coupling`` is Σ_{j∈N_i}(γ_i − γ_j), i.e. ``(L @ γ)_i``.
    """
    return -gains.b * (gamma_dot - gamma_dot_d) - gains.a * coupling + alpha


# ------------------------------------------------------------------------------------ pace


@dataclass(frozen=True)
class PaceProfile:
    """The desired pace γ̇_d(t): piecewise linear through (time, rate) knots, constant after.

    Built from the scenario's ``[[mission.pace]]`` (steps or ramps); a GCS pace change is
    :meth:`with_change`, which returns a new profile (the agent swaps it atomically).
    """

    knots_t_s: tuple[float, ...]
    """Knot times, non-decreasing, first = 0 (a repeated time is a step)."""
    knots_rate: tuple[float, ...]
    """γ̇_d at each knot (after the step, at a repeated time)."""

    @classmethod
    def from_changes(cls, changes: Sequence[tuple[float, float, float]]) -> PaceProfile:
        """From ``(at_s, rate, ramp_s)`` changes in time order, the first at 0."""
        ts: list[float] = []
        rs: list[float] = []
        for at, rate, ramp in changes:
            if not ts:
                ts.append(at)
                rs.append(rate)
                continue
            ts.append(at)
            rs.append(rs[-1])
            ts.append(at + ramp)
            rs.append(rate)
        return cls(tuple(ts), tuple(rs))

    @classmethod
    def constant(cls, rate: float = 1.0) -> PaceProfile:
        """γ̇_d ≡ rate."""
        return cls((0.0,), (rate,))

    def with_change(self, at_s: float, rate: float, ramp_s: float = 0.0) -> PaceProfile:
        """This profile until ``at_s``, then a move to ``rate`` (a step, or a ramp)."""
        start_rate = self.rate_left(at_s)
        keep = [(t, r) for t, r in zip(self.knots_t_s, self.knots_rate, strict=True) if t < at_s]
        if not keep:
            keep = [(0.0, start_rate)] if at_s > 0.0 else []
        ts = [t for t, _ in keep] + [at_s, at_s + ramp_s]
        rs = [r for _, r in keep] + [start_rate, rate]
        return PaceProfile(tuple(ts), tuple(rs))

    def tail(self, max_knots: int) -> PaceProfile:
        """This profile in at most ``max_knots`` (≥ 2) knots: the last ``max_knots − 1`` knots,
        after a constant γ̇_d from 0 s to the first of them. γ̇_d(t) is unchanged from the
        first kept knot on (the profile itself when it has few enough knots)."""
        if len(self.knots_t_s) <= max_knots:
            return self
        if max_knots < 2:
            raise ValueError(f"max_knots must be >= 2, got {max_knots}")
        ts = self.knots_t_s[-(max_knots - 1) :]
        rs = self.knots_rate[-(max_knots - 1) :]
        return PaceProfile((0.0, *ts), (rs[0], *rs))

    def rate(self, t_s: float) -> float:
        """γ̇_d(t)."""
        ts, rs = self.knots_t_s, self.knots_rate
        k = bisect.bisect_right(ts, t_s) - 1
        if k < 0:
            return rs[0]
        if k + 1 >= len(ts):
            return rs[-1]
        t0, t1 = ts[k], ts[k + 1]
        if t1 <= t0:
            return rs[k + 1]
        return rs[k] + (rs[k + 1] - rs[k]) * (t_s - t0) / (t1 - t0)

    def flat_until(self, t_s: float) -> float:
        """How long γ̇_d stays at :meth:`rate` ``(t_s)`` exactly: ``rate(τ) == rate(t_s)`` for
        every ``t_s ≤ τ < flat_until(t_s)`` (``inf`` after the last knot; ``t_s`` itself on
        a ramp). The agent's integrator evaluates γ̇_d once per flat piece with it."""
        ts, rs = self.knots_t_s, self.knots_rate
        k = bisect.bisect_right(ts, t_s) - 1
        if k < 0:
            return ts[0]
        if k + 1 >= len(ts):
            return math.inf
        if ts[k + 1] > ts[k] and rs[k + 1] == rs[k]:  # rs[k] + 0·x on the whole piece
            return ts[k + 1]
        return t_s

    def accel(self, t_s: float) -> float:
        """γ̈_d(t) (0 at steps, which are impulses)."""
        ts, rs = self.knots_t_s, self.knots_rate
        k = bisect.bisect_right(ts, t_s) - 1
        if k < 0 or k + 1 >= len(ts) or ts[k + 1] <= ts[k]:
            return 0.0
        return (rs[k + 1] - rs[k]) / (ts[k + 1] - ts[k])

    def reference(self, t_s: float) -> float:
        """γ_ref(t) = ∫_0^t γ̇_d (exact for the piecewise-linear profile)."""
        ts, rs = self.knots_t_s, self.knots_rate
        total, prev_t, prev_r = 0.0, 0.0, rs[0]
        for t1, r1 in zip(ts, rs, strict=True):
            if t1 <= prev_t:  # first knot or a step
                if t1 <= t_s:
                    prev_r = r1
                continue
            if t1 >= t_s:
                r_at = prev_r + (r1 - prev_r) * (t_s - prev_t) / (t1 - prev_t)
                return total + 0.5 * (prev_r + r_at) * (t_s - prev_t)
            total += 0.5 * (prev_r + r1) * (t1 - prev_t)
            prev_t, prev_r = t1, r1
        return total + prev_r * (t_s - prev_t)

    def rate_left(self, t_s: float) -> float:
        """lim_{τ↑t} γ̇_d(τ) (differs from :meth:`rate` at a step)."""
        ts, rs = self.knots_t_s, self.knots_rate
        k = bisect.bisect_left(ts, t_s) - 1
        if k < 0:
            return rs[0]
        if k + 1 >= len(ts):
            return rs[-1]
        t0, t1 = ts[k], ts[k + 1]
        if t1 <= t0:
            return rs[k + 1]
        return rs[k] + (rs[k + 1] - rs[k]) * (t_s - t0) / (t1 - t0)

    @property
    def breakpoints_s(self) -> tuple[float, ...]:
        """Times where γ̇_d is not smooth (integrators align their steps with them)."""
        return tuple(sorted(set(self.knots_t_s)))


# ------------------------------------------------------------------------------------ fleet


@dataclass(frozen=True)
class FleetRun:
    """A fleet-level integration of the coordination law."""

    t_s: NDArray
    """Sample times, s (step boundaries, including every switch)."""
    gamma: NDArray
    """γ at each sample, shape (len(t), n)."""
    gamma_dot: NDArray
    """γ̇ at each sample, shape (len(t), n)."""


def _time_grid(
    schedule: Schedule, t_end: Fraction, dt: Fraction, extra: Sequence[float]
) -> list[Fraction]:
    points = {Fraction(0), t_end}
    k = 1
    while k * dt < t_end:
        points.add(k * dt)
        k += 1
    t = Fraction(0)
    while True:
        nxt = schedule.next_switch_after(t)
        if nxt is None or nxt >= t_end:
            break
        points.add(nxt)
        t = nxt
    for x in extra:
        fx = Fraction(x)
        if 0 < fx < t_end:
            points.add(fx)
    return sorted(points)


def integrate_fleet(
    schedule: Schedule,
    gains: Gains,
    pace: PaceProfile,
    gamma0: ArrayLike,
    gamma_dot0: ArrayLike,
    t_end_s: float | Fraction,
    dt_s: float | Fraction,
    alpha_fn: Callable[[float, NDArray, NDArray], NDArray] | None = None,
) -> FleetRun:
    """Integrate γ̈ = −b(γ̇ − γ̇_d) − aL(t)γ + ᾱ for the whole fleet with fixed-step RK4.

    Steps have length ``dt_s`` except where a schedule switch or a pace breakpoint falls inside
    one: the step is then cut there, so that no step straddles a switch and L(t) is held
    constant over each step (evaluated at the step's midpoint). Step boundaries are computed in
    exact rationals, so steps stay aligned with switches over long runs.

    Parameters
    ----------
    schedule
        :class:`~tcpf_core.topology.Schedule`.
    alpha_fn
        ᾱ(t, γ, γ̇) for the fleet (default 0: the pure coordination dynamics).
    """
    g = np.array(gamma0, dtype=float)
    gd = np.array(gamma_dot0, dtype=float)
    n = schedule.n
    if g.shape != (n,) or gd.shape != (n,):
        raise ValueError(f"gamma0 and gamma_dot0 need shape ({n},)")
    t_end = _exact(t_end_s)
    dt = _exact(dt_s)
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt_s}")
    grid = _time_grid(schedule, t_end, dt, pace.breakpoints_s)
    zero = np.zeros(n)
    alpha = alpha_fn or (lambda _t, _g, _gd: zero)
    laplacians: dict[int | None, NDArray] = {}
    ts = [0.0]
    G, GD = [g.copy()], [gd.copy()]

    def f(t: float, x: NDArray, v: NDArray, L: NDArray) -> tuple[NDArray, NDArray]:
        return v, coordination_accel(v, L @ x, pace.rate(t), alpha(t, x, v), gains)

    for t0, t1 in itertools.pairwise(grid):
        h, tf = float(t1 - t0), float(t0)
        slot = schedule.slot_index_at((t0 + t1) / 2)
        L = laplacians.get(slot)
        if L is None:
            L = laplacians[slot] = schedule.laplacian_at((t0 + t1) / 2)
        # γ̇_d is smooth inside a step (steps are cut at its breakpoints): evaluate it at the
        # stage times, but take the step's own side of any breakpoint at t0 / t1.
        k1x, k1v = f(tf + 1e-12 * h, g, gd, L)
        k2x, k2v = f(tf + h / 2, g + h / 2 * k1x, gd + h / 2 * k1v, L)
        k3x, k3v = f(tf + h / 2, g + h / 2 * k2x, gd + h / 2 * k2v, L)
        k4x, k4v = f(tf + h * (1 - 1e-12), g + h * k3x, gd + h * k3v, L)
        g = g + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        gd = gd + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        ts.append(float(t1))
        G.append(g.copy())
        GD.append(gd.copy())
    return FleetRun(np.array(ts), np.array(G), np.array(GD))


def _exact(x: float | Fraction) -> Fraction:
    return Fraction(repr(x)) if isinstance(x, float) else Fraction(x)
