"""Coordination core: Q, Lemma 2, ᾱ, the law shared by agent and fleet, the integrator, pace."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.integrate import solve_ivp

from tcpf_core.coordination import (
    Gains,
    PaceProfile,
    alpha_bar,
    coordination_accel,
    coupling_from_neighbours,
    diam,
    integrate_fleet,
    q_matrix,
    xi_tc,
)
from tcpf_core.scenario import load_scenario
from tcpf_core.topology import laplacian

finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 40))
def test_q_properties(n: int) -> None:
    Q = q_matrix(n)
    assert Q.shape == (n - 1, n)
    assert np.allclose(Q @ np.ones(n), 0, atol=1e-12)
    assert np.allclose(Q @ Q.T, np.eye(n - 1), atol=1e-12)
    assert np.allclose(Q.T @ Q, np.eye(n) - np.ones((n, n)) / n, atol=1e-12)


def test_q_recursion_first_cases() -> None:
    assert np.allclose(q_matrix(2), [[2**-0.5, -(2**-0.5)]])
    Q3 = q_matrix(3)
    assert np.allclose(Q3[0], [np.sqrt(2 / 3), -1 / np.sqrt(6), -1 / np.sqrt(6)])
    assert np.allclose(Q3[1], [0, 2**-0.5, -(2**-0.5)])


@settings(max_examples=200, deadline=None)
@given(x=st.integers(2, 12).flatmap(lambda n: arrays(float, n, elements=finite)))
def test_lemma2_inequalities(x: np.ndarray) -> None:
    n = x.size
    qx = np.linalg.norm(q_matrix(n) @ x)
    d = diam(x)
    assert qx / np.sqrt(n) <= d + 1e-9 * (1 + d)
    assert d <= np.sqrt(2) * qx + 1e-9 * (1 + d)


def test_xi_tc_is_zero_exactly_when_coordinated() -> None:
    assert np.allclose(xi_tc([3.0] * 4, [0.9] * 4, 0.9), 0)
    xi = xi_tc([3.0, 3.1, 3.0, 3.0], [0.9] * 4, 0.9)
    assert np.linalg.norm(xi) > 0 and xi.shape == (7,)


def test_alpha_bar_sign_and_scale() -> None:
    v = np.array([0.0, 5.0, 0.0])  # desired point moving north at 5 m/s
    ahead = np.array([0.0, 2.0, 0.0])  # vehicle 2 m ahead of it
    assert alpha_bar(v, ahead, 12.0) == pytest.approx(5 * 2 / (5 + 12))
    assert alpha_bar(v, -ahead, 12.0) < 0
    assert alpha_bar(v, np.array([3.0, 0, 0]), 12.0) == 0.0  # lateral error: no effect
    batch = alpha_bar(np.stack([v, v]), np.stack([ahead, -ahead]), 12.0)
    assert batch.shape == (2,) and batch[0] == -batch[1]


@settings(max_examples=100, deadline=None)
@given(
    gamma=arrays(float, 5, elements=st.floats(-10, 10)),
    gamma_dot=arrays(float, 5, elements=st.floats(0, 2)),
    alpha=arrays(float, 5, elements=st.floats(-1, 1)),
)
def test_agent_and_fleet_share_the_law(gamma, gamma_dot, alpha) -> None:
    """Per-vehicle evaluation from neighbour lists equals the vectorised L@γ form."""
    sched = load_scenario("scenarios/paper_5quad.toml").schedule
    gains = Gains(3.75, 4.82, 12.0)
    g = sched.slots[1].graph
    L = laplacian(g.edges, sched.index)
    fleet = coordination_accel(gamma_dot, L @ gamma, 0.9, alpha, gains)
    for k, vid in enumerate(sched.vehicle_ids):
        nb = [gamma[sched.index[j]] for j in g.neighbours(vid)]
        one = coordination_accel(
            float(gamma_dot[k]),
            coupling_from_neighbours(float(gamma[k]), nb),
            0.9,
            float(alpha[k]),
            gains,
        )
        assert one == pytest.approx(fleet[k], rel=1e-12, abs=1e-9)


def test_integrator_matches_scipy_with_switch_events() -> None:
    """Fixed-step RK4 aligned with switches vs adaptive RK45 restarted at every switch."""
    sc = load_scenario("scenarios/paper_5quad.toml")
    sched, gains = sc.schedule, sc.mission.gains
    pace = sc.mission.pace_profile
    g0 = np.array([0.0, 0.3, -0.2, 0.1, 0.0])
    gd0 = np.ones(5)
    t_end = 16.0  # crosses the pace step at 15.3 s
    run = integrate_fleet(sched, gains, pace, g0, gd0, t_end, Fraction(1, 100))
    # Reference: piecewise integration between consecutive switch / pace instants.
    x = np.concatenate([g0, gd0])
    t = Fraction(0)
    while t < t_end:
        nxt = min(sched.next_switch_after(t), Fraction(t_end))
        if t < Fraction("15.3") < nxt:
            nxt = Fraction("15.3")
        L = sched.laplacian_at(t)
        rate = pace.rate(float(t))

        def rhs(_t, y, L=L, rate=rate):
            return np.concatenate([y[5:], coordination_accel(y[5:], L @ y[:5], rate, 0.0, gains)])

        x = solve_ivp(rhs, (float(t), float(nxt)), x, rtol=1e-11, atol=1e-12).y[:, -1]
        t = nxt
    assert np.allclose(run.gamma[-1], x[:5], atol=1e-8)
    assert np.allclose(run.gamma_dot[-1], x[5:], atol=1e-8)
    # Every switch instant is a step boundary.
    for k in range(1, int(t_end / 0.03)):
        assert np.min(np.abs(run.t_s - 0.03 * k)) < 1e-12


def test_pace_profile() -> None:
    p = PaceProfile.from_changes([(0.0, 1.0, 0.0), (15.3, 0.9, 0.0), (18.0, 1.2, 1.0)])
    assert p.rate(10.0) == 1.0
    assert p.rate(15.3) == 0.9 and p.rate_left(15.3) == 1.0
    assert p.rate(18.5) == pytest.approx(1.05)
    assert p.accel(18.5) == pytest.approx(0.3)
    assert p.rate(30.0) == 1.2
    # γ_ref = ∫γ̇_d, checked against a fine trapezoid sum.
    for t in (0.0, 5.0, 15.3, 16.0, 18.4, 19.0, 25.0):
        ts = np.linspace(0, t, 200001)
        ref = np.trapezoid([p.rate(x) for x in ts], ts) if t > 0 else 0.0
        assert p.reference(t) == pytest.approx(ref, abs=1e-4)
    q = p.with_change(16.0, 0.5)
    assert q.rate(15.9) == 0.9 and q.rate(16.0) == 0.5 and q.rate(19.0) == 0.5
    assert PaceProfile.constant(0.8).reference(10.0) == pytest.approx(8.0)
