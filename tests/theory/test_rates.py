"""Exact rate and consensus weights against long simulations and a second integrator."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tcpf_core.coordination import PaceProfile, integrate_fleet, xi_tc
from tcpf_core.scenario import load_scenario
from tcpf_core.theory.rates import (
    consensus_weights,
    error_dynamics_matrix,
    exact_rate,
    monodromy,
)
from tcpf_core.topology import Schedule, laplacian

PAPER = "scenarios/paper_5quad.toml"


def _paper():
    sc = load_scenario(PAPER)
    return sc.schedule, sc.mission.gains


def test_monodromy_matches_a_second_integrator() -> None:
    """Φ from matrix exponentials equals the transition computed by scipy's adaptive RK45."""
    sched, g = _paper()
    Phi = monodromy(sched, g.a, g.b)
    n = sched.n
    cols = []
    for k in range(2 * n - 1):
        x = np.eye(2 * n - 1)[k]
        for s in sched.slots:
            A = error_dynamics_matrix(laplacian(s.graph.edges, sched.index), g.a, g.b)
            sol = solve_ivp(
                lambda _t, y, A=A: A @ y, (0, float(s.duration_s)), x, rtol=1e-12, atol=1e-14
            )
            x = sol.y[:, -1]
        cols.append(x)
    assert np.allclose(Phi, np.array(cols).T, atol=1e-10)


def test_exact_rate_matches_long_simulation() -> None:
    """The decay of ‖ξ_TC‖ over 40 s of the paper's network matches −ln ρ(Φ)/P."""
    sched, g = _paper()
    rate = exact_rate(sched, g.a, g.b)
    rng = np.random.default_rng(3)
    run = integrate_fleet(
        sched,
        g,
        PaceProfile.constant(1.0),
        rng.normal(0, 1, 5),
        1 + rng.normal(0, 0.2, 5),
        40,
        Fraction(1, 100),
    )
    xi = np.array(
        [np.linalg.norm(xi_tc(a, b, 1.0)) for a, b in zip(run.gamma, run.gamma_dot, strict=True)]
    )
    # Sample once per period (the monodromy's stroboscopic map) and fit the log-slope.
    P = float(sched.period_s)
    idx = [int(np.argmin(np.abs(run.t_s - k * P))) for k in range(int(15 / P), int(35 / P))]
    slope = np.polyfit(run.t_s[idx], np.log(xi[idx]), 1)[0]
    assert -slope == pytest.approx(rate.rate_per_s, rel=0.03)
    assert rate.rate_per_s > 0.1  # orders of magnitude above the paper's guaranteed λ_TC


def test_consensus_value_matches_simulation() -> None:
    sched, g = _paper()
    w = consensus_weights(sched, g.a, g.b)
    assert w.gamma.sum() == pytest.approx(1.0)
    g0 = np.array([0.0, 0.5, -0.2, 0.3, -0.4])
    gd0 = np.array([1.0, 1.1, 0.9, 1.0, 1.2])
    run = integrate_fleet(sched, g, PaceProfile.constant(1.0), g0, gd0, 40, Fraction(1, 100))
    settled = run.gamma[-1] - run.t_s[-1]
    assert np.ptp(settled) < 1e-6
    assert settled.mean() == pytest.approx(w.settled_offset(g0, gd0, 1.0), abs=1e-6)
    # On this digraph the weights are far from uniform (docs/theory.md § Findings): the mean would
    # be wrong.
    assert abs(settled.mean() - (g0.mean() + (gd0 - 1).mean() / g.b)) > 0.01


def test_constant_graph_weights_are_the_left_null_vector() -> None:
    """For a time-invariant digraph, ℓ_γ = w (left null vector of L) and ℓ_γ̇ = w/b."""
    edges = [(2, 1), (3, 2), (1, 3), (4, 1)]
    sched = Schedule.from_edge_lists([1, 2, 3, 4], [(edges, Fraction(1, 10))])
    a, b = 2.0, 3.0
    cw = consensus_weights(sched, a, b)
    L = laplacian(edges, sched.index)
    assert np.allclose(cw.gamma @ L, 0, atol=1e-10)
    assert np.allclose(cw.gamma, cw.averaged_laplacian, atol=1e-9)
    assert np.allclose(cw.gamma_dot, cw.gamma / b, atol=1e-9)
    # Vehicle 4 only listens: it has no say in the consensus.
    assert cw.gamma[3] == pytest.approx(0.0, abs=1e-12)


def test_finite_schedule_rate_is_the_tail_rate() -> None:
    tail = [(2, 1), (3, 2)]
    sched = Schedule.from_edge_lists(
        [1, 2, 3], [([(1, 2)], Fraction(1, 2))], periodic=False, tail=tail
    )
    a, b = 1.0, 2.0
    r = exact_rate(sched, a, b)
    A = error_dynamics_matrix(laplacian(tail, sched.index), a, b)
    assert r.rate_per_s == pytest.approx(-np.linalg.eigvals(A).real.max())
    assert r.spectral_radius is None


def test_disconnected_network_does_not_converge() -> None:
    sched = Schedule.from_edge_lists([1, 2, 3], [([(2, 1)], Fraction(1, 10))])
    r = exact_rate(sched, 1.0, 2.0)
    # Exactly 0 (not the rounding of ρ = 1), so that time constants read as infinite.
    assert r.rate_per_s == 0.0 and r.spectral_radius == 1.0
    assert r.time_constant_s == float("inf")
    tail = Schedule.from_edge_lists(
        [1, 2, 3], [([(1, 2)], Fraction(1, 2))], periodic=False, tail=[(2, 1)]
    )
    assert exact_rate(tail, 1.0, 2.0).rate_per_s == 0.0
    with pytest.raises(ValueError, match="not unique"):
        consensus_weights(sched, 1.0, 2.0)
