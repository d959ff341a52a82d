"""The paper's guaranteed constants: Lemma 1 (δ', k, λ), the theorem (k_φ, λ_TC) and its gain
condition U − 3λ_TC M₂ ⪰ 0.

All of these are *sufficient* bounds from the paper's proof. They are astronomically
conservative for realistic networks (λ ~ δ'^n / (nT) with δ' ≪ 1), so every quantity that can
underflow is also returned as a logarithm, and 1 − δ'^n is handled with ``log1p``.

Findings recorded in ``docs/theory.md`` (checked by the tests):

* The theorem states λ_TC ≤ λ/(6nk²), but the proof's matrix needs
  c₃ − 3λ_TC·c₂ ≥ 0 with c₂ = k_φ²c₃/(2λ), i.e. λ_TC ≤ 2λ/(3k_φ²) = λ/(3nk²): the stated rate is
  half the one the proof allows. At the proof's limit the (1,1) entry vanishes and the matrix
  cannot be PSD (its off-diagonal entry is non-zero), so a usable λ_TC is strictly smaller; the
  stated λ/(6nk²) gives (1,1) = c₃/2.
* The proof bounds ‖L(t)‖ ≤ n; that holds for undirected graphs but not for digraphs
  (:func:`laplacian_norm_counterexample`).
* With the paper's own gains (a = 3.75, b = 4.82) the gain condition fails by many orders of
  magnitude: the coupling term grows like k_φ²/λ, which is ~1e10 for the paper's network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from tcpf_core.topology import Schedule, laplacian

__all__ = [
    "GainCondition",
    "Lemma1Bounds",
    "TheoremBounds",
    "gain_condition",
    "laplacian_norm_counterexample",
    "lemma1_bounds",
    "max_laplacian_norm",
    "theorem_bounds",
]


@dataclass(frozen=True)
class Lemma1Bounds:
    """Lemma 1: diam(x(t)) ≤ diam(x(0))·k·e^{−λt} for ẋ = −(a/b)L(t)x under Assumption 3."""

    n: int
    """Number of vehicles."""
    a_over_b: float
    """Gain ratio a/b, 1/s."""
    T_s: float
    """Window length T of Assumption 3, s."""
    delta_s: float
    """Threshold δ of Assumption 3, s."""
    delta_prime: float
    """δ' = min{1, (a/b)δ}·e^{−(n−1)(a/b)T} (dimensionless)."""
    log_delta_prime: float
    """ln δ' (exact even when δ' underflows)."""
    k: float
    """k = 1/(1 − δ'^n)."""
    lam_per_s: float
    """λ = −ln(1 − δ'^n)/(nT), 1/s (computed with log1p; 0.0 only if it underflows)."""
    log10_lam: float
    """log₁₀ λ (finite even when λ underflows)."""


@dataclass(frozen=True)
class GainCondition:
    """Whether U − 3λ_TC·M₂ ⪰ 0 for some β > 0 (the theorem's requirement on a, b)."""

    holds: bool
    """Whether some β > 0 makes the matrix positive semi-definite."""
    beta: float | None
    """A β that does (the one maximising the determinant), else ``None``."""
    b_required: float
    """Smallest b that satisfies the condition with the same ratio a/b (and T, δ, n)."""
    reason: str
    """Why it fails (empty when it holds)."""


@dataclass(frozen=True)
class TheoremBounds:
    """The theorem's constants for given n, a, b, T, δ."""

    lemma1: Lemma1Bounds
    """Lemma 1's constants."""
    k_phi: float
    """k_φ = √(2n)·k."""
    lambda_tc_paper_per_s: float
    """λ_TC = λ/(6nk²): the rate the theorem states, 1/s."""
    lambda_tc_proof_limit_per_s: float
    """2λ/(3k_φ²) = λ/(3nk²): the largest λ_TC the proof's (1,1) entry allows, 1/s."""
    log10_lambda_tc_paper: float
    """log₁₀ of the stated λ_TC."""
    gain_condition: GainCondition
    """The gain condition evaluated with the stated λ_TC."""


def lemma1_bounds(
    n: int, a: float, b: float, T_s: float | Fraction, delta_s: float | Fraction
) -> Lemma1Bounds:
    """Lemma 1's δ', k and λ.

    Parameters
    ----------
    n
        Number of vehicles (≥ 2).
    a, b
        Coordination gains (> 0).
    T_s, delta_s
        Assumption-3 window T and threshold δ, seconds, 0 < δ ≤ T.
    """
    if n < 2:
        raise ValueError("Lemma 1 needs n >= 2 vehicles")
    if not (a > 0 and b > 0):
        raise ValueError("gains a and b must be > 0")
    T, delta = float(T_s), float(delta_s)
    if not 0 < delta <= T:
        raise ValueError(f"need 0 < delta <= T, got delta={delta}, T={T}")
    r = a / b
    log_dp = math.log(min(1.0, r * delta)) - (n - 1) * r * T
    log_dpn = n * log_dp  # ln δ'^n
    dpn = math.exp(log_dpn)  # may underflow to 0
    delta_prime = math.exp(log_dp)
    if dpn >= 1.0:  # δ' = 1 only if n = 1 or T = 0, excluded above
        raise ValueError("delta' >= 1: degenerate bounds")
    # -ln(1 - δ'^n) = -log1p(-δ'^n) ≈ δ'^n for tiny δ'^n.
    neg_log = -math.log1p(-dpn) if dpn > 0.0 else 0.0
    lam = neg_log / (n * T)
    if dpn > 1e-8:
        log10_lam = math.log10(neg_log / (n * T))
    else:  # -log1p(-x) = x (1 + x/2 + ...) : use the leading term in logs
        log10_lam = (log_dpn + math.log1p(dpn / 2.0)) / math.log(10.0) - math.log10(n * T)
    k = 1.0 / (1.0 - dpn)
    return Lemma1Bounds(n, r, T, delta, delta_prime, log_dp, k, lam, log10_lam)


def gain_condition(
    n: int, a: float, b: float, lem: Lemma1Bounds, lambda_tc: float | None = None
) -> GainCondition:
    """Decide U − 3λ_TC·M₂ ⪰ 0 for some β > 0 (with c₃ = c₄, which scales out).

    With A₁₁ = 1 − 3λ_TC·k_φ²/(2λ), m = (a/b)n, K = k_φ²/λ and D = b − m − 3λ_TC/2, the matrix
    is [[A₁₁, −m(K+β)/2], [−m(K+β)/2, βD]]. It is PSD for some β > 0 iff A₁₁ > 0, D > 0 and
    K ≤ A₁₁·D/m², the determinant being maximal at β = 2A₁₁D/m² − K. Computed in logarithms
    because K overflows for realistic networks.
    """
    log_k = math.log(lem.k)
    log_kphi2 = math.log(2 * n) + 2 * log_k
    log_lam = lem.log10_lam * math.log(10.0)
    if lambda_tc is None:
        lambda_tc_ratio = 1.0 / (6 * n * lem.k**2)  # λ_TC / λ for the stated rate
    else:
        lambda_tc_ratio = lambda_tc / lem.lam_per_s if lem.lam_per_s > 0 else math.inf
    a11 = 1.0 - 3.0 * lambda_tc_ratio * math.exp(log_kphi2) / 2.0
    lambda_tc_abs = lambda_tc_ratio * math.exp(log_lam) if log_lam > -700 else 0.0
    m = a / b * n
    log_K = log_kphi2 - log_lam  # ln(k_φ²/λ)
    D = b - m - 1.5 * lambda_tc_abs
    # b_required: smallest b with b - m - 1.5λ_TC >= K m² / A11 for fixed a/b (m fixed).
    if a11 <= 0:
        b_req = math.inf
    else:
        log_term = log_K + 2 * math.log(m) - math.log(a11)
        b_req = m + 1.5 * lambda_tc_abs + (math.exp(log_term) if log_term < 700 else math.inf)
    if a11 <= 0:
        return GainCondition(False, None, b_req, f"(1,1) entry {a11:.3g} <= 0: λ_TC too large")
    if D <= 0:
        return GainCondition(
            False, None, b_req, f"b − (a/b)n − 1.5λ_TC = {D:.3g} <= 0: b too small for a/b"
        )
    log_rhs = math.log(a11 * D) - 2 * math.log(m)
    if log_K > log_rhs:
        return GainCondition(
            False,
            None,
            b_req,
            f"k_φ²/λ = 10^{log_K / math.log(10):.1f} exceeds A₁₁·D/m² = {math.exp(log_rhs):.3g}",
        )
    beta = 2 * a11 * D / m**2 - math.exp(log_K)
    return GainCondition(True, beta, b_req, "")


def theorem_bounds(
    n: int, a: float, b: float, T_s: float | Fraction, delta_s: float | Fraction
) -> TheoremBounds:
    """Lemma 1, the theorem's k_φ and λ_TC, and the gain condition for the stated λ_TC."""
    lem = lemma1_bounds(n, a, b, T_s, delta_s)
    k_phi = math.sqrt(2 * n) * lem.k
    lam_paper = lem.lam_per_s / (6 * n * lem.k**2)
    lam_limit = 2 * lem.lam_per_s / (3 * k_phi**2)
    log10_paper = lem.log10_lam - math.log10(6 * n) - 2 * math.log10(lem.k)
    cond = gain_condition(n, a, b, lem)
    return TheoremBounds(lem, k_phi, lam_paper, lam_limit, log10_paper, cond)


def max_laplacian_norm(schedule: Schedule) -> float:
    """max over the schedule's graphs of the spectral norm ‖L‖₂ (the proof assumes ≤ n)."""
    graphs = [s.graph for s in schedule.slots]
    if schedule.tail is not None:
        graphs.append(schedule.tail)
    return max(float(np.linalg.norm(laplacian(g.edges, schedule.index), 2)) for g in graphs)


def laplacian_norm_counterexample() -> tuple[int, tuple[tuple[int, int], ...], float]:
    """A digraph on 3 nodes with ‖L‖₂ > 3 = n: the proof's ‖L(t)‖ ≤ n fails for digraphs.

    Found by exhaustive search over all 64 digraphs on 3 nodes (``tests/theory``).
    """
    edges = ((1, 2), (1, 3), (2, 1), (2, 3), (3, 1))
    index = {1: 0, 2: 1, 3: 2}
    return 3, edges, float(np.linalg.norm(laplacian(edges, index), 2))
