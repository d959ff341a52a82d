"""Lemma 1 / theorem constants against high-precision arithmetic, and the gain condition
against a direct search over β."""

from __future__ import annotations

import itertools
import math
from decimal import Decimal, getcontext

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcpf_core.scenario import load_scenario
from tcpf_core.theory.bounds import (
    gain_condition,
    laplacian_norm_counterexample,
    lemma1_bounds,
    max_laplacian_norm,
    theorem_bounds,
)
from tcpf_core.topology import laplacian


def _lambda_decimal(n: int, a: float, b: float, T: float, delta: float) -> Decimal:
    """λ = −ln(1 − δ'^n)/(nT) with ~50 significant digits whatever the size of δ'^n."""
    getcontext().prec = 60
    r = Decimal(a) / Decimal(b)
    dp = min(Decimal(1), r * Decimal(delta)) * (-(n - 1) * r * Decimal(T)).exp()
    x = dp**n
    if x < Decimal("1e-30"):  # −ln(1 − x) = x + x²/2 + …: the series to 60 digits
        return (x + x * x / 2) / (n * Decimal(T))
    getcontext().prec = 100  # keep 1 − x distinguishable from 1
    return -((1 - x).ln()) / (n * Decimal(T))


@settings(max_examples=100, deadline=None)
@given(
    n=st.integers(2, 30),
    a=st.floats(0.1, 10),
    b=st.floats(0.1, 10),
    T=st.floats(0.01, 5),
    frac=st.floats(0.01, 1.0),
)
def test_lemma1_lambda_keeps_its_digits(n: int, a: float, b: float, T: float, frac: float) -> None:
    delta = T * frac
    lem = lemma1_bounds(n, a, b, T, delta)
    ref = _lambda_decimal(n, a, b, T, delta)
    if ref > Decimal("1e-300"):
        assert lem.lam_per_s == pytest.approx(float(ref), rel=1e-12)
    # log10 λ stays finite and right even where λ underflows.
    assert lem.log10_lam == pytest.approx(float(ref.log10()), rel=1e-12, abs=1e-9)
    assert lem.k >= 1.0


def test_naive_formula_loses_digits_for_the_paper() -> None:
    """Without log1p, λ for the paper's network keeps only ~7 digits; ours keeps all."""
    lem = lemma1_bounds(5, 3.75, 4.82, 0.09, 0.03)
    ref = float(_lambda_decimal(5, 3.75, 4.82, 0.09, 0.03))
    naive = -math.log(1 - lem.delta_prime**5) / (5 * 0.09)
    assert abs(lem.lam_per_s - ref) / ref < 1e-14
    assert abs(naive - ref) / ref > 1e-10


def _psd_for_some_beta(
    n: int, a: float, b: float, lam: float, k: float, lam_tc: float
) -> tuple[bool, float]:
    """Direct search: min eigenvalue of U − 3λ_TC M₂ over a dense log grid of β (c₃ = 1)."""
    kphi2 = 2 * n * k**2
    best = -math.inf
    for beta in np.logspace(-8, 8, 4001):
        u11 = 1 - 3 * lam_tc * kphi2 / (2 * lam)
        off = -0.5 * ((a / b) * n * kphi2 / lam + beta * (a / b) * n)
        u22 = beta * (b - (a / b) * n - 1.5 * lam_tc)
        ev = np.linalg.eigvalsh(np.array([[u11, off], [off, u22]]))[0]
        best = max(best, ev / max(1.0, beta))
    return best >= -1e-12, best


@pytest.mark.parametrize(
    ("n", "a", "b", "T", "delta"),
    [
        (2, 0.5, 20.0, 0.5, 0.5),  # strong network, large damping: should hold
        (2, 1.0, 50.0, 1.0, 1.0),
        (3, 0.5, 30.0, 0.3, 0.3),
        (5, 3.75, 4.82, 0.09, 0.03),  # the paper: fails
        (2, 2.0, 3.0, 1.0, 1.0),
    ],
)
def test_gain_condition_closed_form_matches_search(n, a, b, T, delta) -> None:
    lem = lemma1_bounds(n, a, b, T, delta)
    lam_tc = lem.lam_per_s / (6 * n * lem.k**2)
    cond = gain_condition(n, a, b, lem)
    found, _ = _psd_for_some_beta(n, a, b, lem.lam_per_s, lem.k, lam_tc)
    assert cond.holds == found
    if cond.holds:
        assert cond.beta is not None and cond.beta > 0
        # At the returned β the matrix is PSD.
        kphi2 = 2 * n * lem.k**2
        off = -0.5 * ((a / b) * n * kphi2 / lem.lam_per_s + cond.beta * (a / b) * n)
        U = np.array([[0.5, off], [off, cond.beta * (b - (a / b) * n - 1.5 * lam_tc)]])
        assert np.linalg.eigvalsh(U)[0] >= -1e-9 * abs(off)
        assert cond.b_required <= b
    else:
        assert cond.reason


def test_paper_gains_fail_the_theorem() -> None:
    tb = theorem_bounds(5, 3.75, 4.82, 0.09, 0.03)
    assert not tb.gain_condition.holds
    assert tb.gain_condition.b_required > 1e9
    # Stated rate is half the proof's limit 2λ/(3k_φ²).
    assert tb.lambda_tc_proof_limit_per_s == pytest.approx(2 * tb.lambda_tc_paper_per_s)
    assert tb.k_phi == pytest.approx(math.sqrt(10) * tb.lemma1.k)


def test_proof_limit_rate_makes_the_matrix_singular() -> None:
    lem = lemma1_bounds(2, 0.5, 20.0, 0.5, 0.5)
    limit = 2 * lem.lam_per_s / (3 * 2 * 2 * lem.k**2)
    assert not gain_condition(2, 0.5, 20.0, lem, lambda_tc=limit).holds


def test_laplacian_norm_exceeds_n_for_digraphs() -> None:
    """Exhaustive search over digraphs on 3 nodes: max ‖L‖₂ > 3."""
    nodes = (1, 2, 3)
    index = {v: k for k, v in enumerate(nodes)}
    pairs = [(i, j) for i in nodes for j in nodes if i != j]
    best = 0.0
    for mask in range(1 << len(pairs)):
        edges = [p for k, p in enumerate(pairs) if mask >> k & 1]
        best = max(best, float(np.linalg.norm(laplacian(edges, index), 2)))
    n, edges, norm = laplacian_norm_counterexample()
    assert norm > n
    assert norm == pytest.approx(best)
    # Undirected graphs do satisfy ‖L‖ ≤ n.
    for r in range(len(pairs) + 1):
        for und in itertools.combinations([(1, 2), (1, 3), (2, 3)], min(r, 3)):
            sym = [*und, *((j, i) for i, j in und)]
            assert np.linalg.norm(laplacian(sym, index), 2) <= 3 + 1e-12


def test_paper_schedule_satisfies_the_norm_bound() -> None:
    sched = load_scenario("scenarios/paper_5quad.toml").schedule
    assert max_laplacian_norm(sched) <= sched.n
