"""Exact asymptotic convergence of the coordination error, and where consensus settles.

With ᾱ = 0 and a constant γ̇_d, the coordination error ξ_TC = [Qγ; γ̇ − γ̇_d1] obeys the linear
time-varying system (using L·QᵀQ = L, since L1 = 0)

    d/dt [Qγ; ξ₂] = A(t) [Qγ; ξ₂],    A = [[0, Q], [−aLQᵀ, −bI]]    (2n − 1 states).

For a periodic schedule with slots (L_k, τ_k) the one-period transition (monodromy) matrix is
Φ = e^{A_m τ_m} ··· e^{A_1 τ_1}; ‖ξ_TC‖ decays asymptotically like ρ(Φ)^{t/P}, i.e. at the
**exact rate** −ln ρ(Φ)/P. For a finite schedule the tail graph decides: the rate is
−max Re λ(A_tail).

Where γ settles: in the deviations δγ = γ − γ_ref(t)1 (γ_ref = ∫γ̇_d) the full 2n-state system
[δγ; δγ̇] has the eigenvalue 1 of its monodromy with right eigenvector [1; 0]. Its left
eigenvector ℓ = [ℓ_γ; ℓ_γ̇] (normalised Σℓ_γ = 1) gives the consensus offset
c = ℓ_γᵀδγ(0) + ℓ_γ̇ᵀδγ̇(0). For a constant Laplacian, ℓ_γ is the left null vector w of L and
ℓ_γ̇ = w/b; on a digraph w is *not* uniform (docs/theory.md § Findings).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm, null_space

from tcpf_core.coordination import q_matrix
from tcpf_core.topology import Schedule, laplacian

__all__ = [
    "ConsensusWeights",
    "ExactRate",
    "consensus_weights",
    "error_dynamics_matrix",
    "exact_rate",
    "full_error_matrix",
    "monodromy",
]


def error_dynamics_matrix(L: NDArray, a: float, b: float) -> NDArray:
    """A = [[0, Q], [−aLQᵀ, −bI]] of the coordination error ξ_TC for a fixed Laplacian."""
    n = L.shape[0]
    Q = q_matrix(n)
    A = np.zeros((2 * n - 1, 2 * n - 1))
    A[: n - 1, n - 1 :] = Q
    A[n - 1 :, : n - 1] = -a * L @ Q.T
    A[n - 1 :, n - 1 :] = -b * np.eye(n)
    return A


def full_error_matrix(L: NDArray, a: float, b: float) -> NDArray:
    """d/dt [δγ; e] for δγ = γ − ∫γ̇_d and e = γ̇ − γ̇_d with ᾱ = 0 (2n states, the consensus
    direction kept), for a fixed Laplacian."""
    n = L.shape[0]
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -a * L
    A[n:, n:] = -b * np.eye(n)
    return A


def _slot_laplacians(schedule: Schedule) -> list[tuple[NDArray, float]]:
    return [(laplacian(s.graph.edges, schedule.index), float(s.duration_s)) for s in schedule.slots]


def monodromy(schedule: Schedule, a: float, b: float, *, full: bool = False) -> NDArray:
    """One-period transition matrix of ξ_TC (or of [δγ; δγ̇] with ``full=True``).

    For a finite schedule: the transition over its finite part.
    """
    build = full_error_matrix if full else error_dynamics_matrix
    size = 2 * schedule.n if full else 2 * schedule.n - 1
    Phi = np.eye(size)
    cache: dict[tuple[frozenset, float], NDArray] = {}
    for s, (L, tau) in zip(schedule.slots, _slot_laplacians(schedule), strict=True):
        key = (s.graph.edges, tau)
        E = cache.get(key)
        if E is None:
            E = expm(build(L, a, b) * tau)
            cache[key] = E
        Phi = E @ Phi
    return Phi


_MARGINAL = 1e-10
"""|ρ − 1| (or |Re λ|) at or below which the dominant mode is the marginal one, rounding apart."""


@dataclass(frozen=True)
class ExactRate:
    """Exact asymptotic decay of ‖ξ_TC‖ (ᾱ = 0, constant γ̇_d)."""

    rate_per_s: float
    """Asymptotic exponential rate: ‖ξ_TC(t)‖ ~ e^{−rate·t}, 1/s."""
    spectral_radius: float | None
    """ρ(Φ) of the one-period monodromy (periodic schedules), else ``None``."""
    period_s: float | None
    """The period P (periodic schedules), else ``None``."""
    dominant_eigenvalue: complex
    """The eigenvalue that sets the rate (of Φ, or of A_tail for finite schedules)."""

    @property
    def time_constant_s(self) -> float:
        """1/rate: the e-folding time of the coordination error, s."""
        return math.inf if self.rate_per_s <= 0 else 1.0 / self.rate_per_s


def exact_rate(schedule: Schedule, a: float, b: float) -> ExactRate:
    """The exact asymptotic convergence rate of the coordination error.

    Periodic schedules: −ln ρ(Φ)/P from the one-period monodromy Φ. Finite schedules: the tail
    graph's −max Re λ(A_tail). A rate ≤ 0 means the coordination error does not converge.
    A ρ within ``_MARGINAL`` of 1 (a Re λ within ``_MARGINAL`` of 0) is the marginal case of a
    network without a spanning tree, whose reduced dynamics keep an eigenvalue 1 (0) exactly:
    its rate is reported as exactly 0, not as the ±1e-14 of rounding.
    """
    if schedule.n < 2:
        raise ValueError("coordination needs at least 2 vehicles")
    if schedule.periodic:
        Phi = monodromy(schedule, a, b)
        eig = np.linalg.eigvals(Phi)
        k = int(np.argmax(np.abs(eig)))
        rho = float(abs(eig[k]))
        P = float(schedule.period_s)
        if abs(rho - 1.0) <= _MARGINAL:
            return ExactRate(0.0, 1.0, P, complex(eig[k]))
        rate = -math.log(rho) / P if rho > 0 else math.inf
        return ExactRate(rate, rho, P, complex(eig[k]))
    assert schedule.tail is not None
    A = error_dynamics_matrix(laplacian(schedule.tail.edges, schedule.index), a, b)
    eig = np.linalg.eigvals(A)
    k = int(np.argmax(eig.real))
    re = float(eig[k].real)
    return ExactRate(0.0 if abs(re) <= _MARGINAL else -re, None, None, complex(eig[k]))


@dataclass(frozen=True)
class ConsensusWeights:
    """Where γ settles: c = Σ_i gamma_i·δγ_i(0) + Σ_i gamma_dot_i·δγ̇_i(0)."""

    vehicle_ids: tuple[int, ...]
    """Vehicle order of the weight vectors."""
    gamma: NDArray
    """ℓ_γ: weights of the initial virtual-time deviations (sum 1)."""
    gamma_dot: NDArray
    """ℓ_γ̇: weights of the initial rate deviations, s."""
    averaged_laplacian: NDArray
    """Left null vector of the period-averaged Laplacian (sum 1), the first-order estimate."""

    def settled_offset(self, gamma0: NDArray, gamma_dot0: NDArray, gamma_dot_d: float) -> float:
        """Predicted common offset c of γ_i(t) − γ_ref(t) (γ_ref(0) = 0, ᾱ = 0)."""
        g0 = np.asarray(gamma0, dtype=float)
        gd0 = np.asarray(gamma_dot0, dtype=float) - gamma_dot_d
        return float(self.gamma @ g0 + self.gamma_dot @ gd0)


def consensus_weights(schedule: Schedule, a: float, b: float) -> ConsensusWeights:
    """Left eigenvector of the full monodromy at eigenvalue 1 (periodic), or of the tail."""
    n = schedule.n
    if schedule.periodic:
        Phi = monodromy(schedule, a, b, full=True)
        M = Phi.T - np.eye(2 * n)
        P = float(schedule.period_s)
        Lbar = sum((L * tau for L, tau in _slot_laplacians(schedule)), np.zeros((n, n))) / P
    else:
        assert schedule.tail is not None
        Lbar = laplacian(schedule.tail.edges, schedule.index)
        M = full_error_matrix(Lbar, a, b).T
    ns = null_space(M, rcond=1e-9)
    if ns.shape[1] != 1:
        raise ValueError(
            f"consensus is not unique: the eigenvalue-1 left eigenspace has dimension {ns.shape[1]}"
            " (the schedule does not contain a spanning tree over a period)"
        )
    ell = ns[:, 0]
    # Normalise so that ℓᵀ[1; 0] = 1 (a unit common offset is preserved).
    ell = ell / ell[:n].sum()
    wn = null_space(Lbar.T, rcond=1e-9)
    w = wn[:, 0] / wn[:, 0].sum() if wn.shape[1] == 1 else np.full(n, np.nan)
    return ConsensusWeights(tuple(schedule.vehicle_ids), ell[:n], ell[n:], w)
