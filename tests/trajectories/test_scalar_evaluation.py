"""The scalar fast path of trajectory evaluation against the numpy reference.

``Trajectory.state_floats`` (Horner on Python floats, :func:`horner_bernstein3`) is what the
agent calls every tick; ``Trajectory.state`` (a Bernstein basis applied with numpy) and
``bernstein.evaluate`` are the references it must reproduce, to rounding, for any degree,
any control points and any virtual time, including outside [0, t_f].
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tcpf_core.trajectories import bernstein
from tcpf_core.trajectories.trajectory import Trajectory, _horner_table, horner_bernstein3

_EPS = float(np.finfo(np.float64).eps)

control_points = st.integers(min_value=0, max_value=14).flatmap(
    lambda n: arrays(
        np.float64,
        (n + 1, 3),
        elements=st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False),
    )
)


def _tolerance(coeffs: np.ndarray) -> float:
    """A rounding bound of Bernstein evaluation: a small multiple of n·ε·max|c|."""
    n = coeffs.shape[0] - 1
    return 64.0 * (n + 1) * _EPS * (float(np.max(np.abs(coeffs))) + 1e-300)


@settings(max_examples=300, deadline=None)
@given(control_points, st.floats(0.0, 1.0))
def test_horner_matches_the_bernstein_basis(cp: np.ndarray, s: float) -> None:
    fast = horner_bernstein3(_horner_table(cp), s)
    ref = bernstein.evaluate(cp, s)
    assert np.max(np.abs(np.array(fast) - ref)) <= _tolerance(cp)


@settings(max_examples=100, deadline=None)
@given(control_points)
def test_horner_gives_the_end_points_exactly(cp: np.ndarray) -> None:
    table = _horner_table(cp)
    assert horner_bernstein3(table, 0.0) == tuple(float(x) for x in cp[0])
    assert horner_bernstein3(table, 1.0) == tuple(float(x) for x in cp[-1])


@settings(max_examples=300, deadline=None)
@given(
    control_points,
    st.floats(0.5, 100.0),
    st.one_of(
        st.floats(-0.2, 1.2),  # as a fraction of t_f: inside, and both sides outside
        st.sampled_from([0.0, 1.0, 0.5, -1e-12, 1.0 + 1e-12]),
    ),
)
def test_state_floats_matches_state(cp: np.ndarray, t_f: float, frac: float) -> None:
    tr = Trajectory.from_control_points(cp, t_f)
    t = frac * t_f
    ref = tr.state(t)
    p, v, a = tr.state_floats(t)
    for fast, want, curve in (
        (p, ref.position_enu_m, tr.curve),
        (v, ref.velocity_enu_m_s, tr.derivative_curve(1)),
        (a, ref.acceleration_enu_m_s2, tr.derivative_curve(2)),
    ):
        assert all(type(x) is float for x in fast)
        tol = _tolerance(curve.to_degree(tr.degree).control_points)
        assert np.max(np.abs(np.array(fast) - want)) <= tol


def test_state_floats_outside_holds_the_end_points_exactly() -> None:
    cp = np.random.default_rng(4).normal(scale=30.0, size=(11, 3))
    tr = Trajectory.from_control_points(cp, 19.86)
    for t in (-3.0, -1e-9, 19.86 + 1e-9, 50.0):
        p, v, a = tr.state_floats(t)
        ref = tr.state(t)
        assert p == tuple(ref.position_enu_m.tolist())
        assert v == (0.0, 0.0, 0.0) and a == (0.0, 0.0, 0.0)


def test_state_floats_nan_gives_nan() -> None:
    tr = Trajectory.from_control_points(np.eye(3) * 5.0, 10.0)
    p, v, a = tr.state_floats(math.nan)
    assert all(math.isnan(x) for x in (*p, *v, *a))
