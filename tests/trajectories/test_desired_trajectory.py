"""Trajectory (p_d, ṗ_d, p̈_d for the controller) and FleetTrajectories."""

from __future__ import annotations

import numpy as np
import pytest

from tcpf_core.scenario import TrajectoryConfig
from tcpf_core.trajectories.bezier import BezierCurve
from tcpf_core.trajectories.trajectory import FleetTrajectories, Trajectory

T_F = 19.86


def make(seed: int, degree: int = 10) -> Trajectory:
    rng = np.random.default_rng(seed)
    return Trajectory.from_control_points(rng.normal(scale=20.0, size=(degree + 1, 3)), T_F)


def test_from_config_reads_scenario_tables() -> None:
    cfg = TrajectoryConfig(
        vehicle=3, control_points_enu_m=((0.0, 0.0, 10.0), (5.0, 50.0, 10.0), (0.0, 150.0, 20.0))
    )
    tr = Trajectory.from_config(cfg, T_F)
    assert tr.degree == 2 and tr.t_f_s == T_F
    np.testing.assert_allclose(tr.position(0.0), [0.0, 0.0, 10.0])
    np.testing.assert_allclose(tr.position(T_F), [0.0, 150.0, 20.0])
    np.testing.assert_allclose(tr.position(T_F / 2), [2.5, 62.5, 12.5])


def test_shapes_for_scalars_and_arrays() -> None:
    tr = make(1)
    for f in (tr.position, tr.velocity, tr.acceleration, tr.jerk):
        assert f(3.0).shape == (3,)
        assert f(np.linspace(0.0, T_F, 7)).shape == (7, 3)
        assert f(np.zeros((2, 4))).shape == (2, 4, 3)


def test_derivatives_against_finite_differences() -> None:
    tr = make(2)
    t = np.linspace(0.5, T_F - 0.5, 25)
    h = 1e-4
    for f, df in (
        (tr.position, tr.velocity),
        (tr.velocity, tr.acceleration),
        (tr.acceleration, tr.jerk),
    ):
        fd = (f(t + h) - f(t - h)) / (2 * h)
        np.testing.assert_allclose(df(t), fd, rtol=1e-6, atol=1e-5)


def test_outside_the_interval_holds_the_end_points_with_zero_derivatives() -> None:
    tr = make(3)
    t = np.array([-5.0, -1e-9, 0.0, T_F, T_F + 1e-9, 40.0])
    p = tr.position(t)
    np.testing.assert_array_equal(p[0], tr.control_points_enu_m[0])
    np.testing.assert_array_equal(p[1], tr.control_points_enu_m[0])
    np.testing.assert_array_equal(p[4], tr.control_points_enu_m[-1])
    np.testing.assert_array_equal(p[5], tr.control_points_enu_m[-1])
    for f in (tr.velocity, tr.acceleration, tr.jerk):
        v = f(t)
        assert not v[[0, 1, 4, 5]].any()
        assert v[[2, 3]].any()  # on the closed interval: the curve's (one-sided) derivative
    assert not tr.velocity(50.0).any()
    st = tr.state(50.0)
    np.testing.assert_array_equal(st.position_enu_m, tr.control_points_enu_m[-1])
    assert not st.velocity_enu_m_s.any() and not st.acceleration_enu_m_s2.any()
    st0 = tr.state(-2.0)
    np.testing.assert_array_equal(st0.position_enu_m, tr.control_points_enu_m[0])


@pytest.mark.parametrize("t", [0.0, 1e-7, 3.3, 9.93, T_F - 1e-9, T_F])
def test_state_equals_the_separate_evaluations(t: float) -> None:
    tr = make(4, degree=7)
    st = tr.state(t)
    np.testing.assert_allclose(st.position_enu_m, tr.position(t), atol=1e-11)
    np.testing.assert_allclose(st.velocity_enu_m_s, tr.velocity(t), atol=1e-11)
    np.testing.assert_allclose(st.acceleration_enu_m_s2, tr.acceleration(t), atol=1e-11)


def test_state_agrees_with_de_casteljau() -> None:
    tr = make(5)
    v = tr.derivative_curve(1)
    a = tr.derivative_curve(2)
    for t in np.linspace(0.0, T_F, 13):
        st = tr.state(float(t))
        np.testing.assert_allclose(st.position_enu_m, tr.curve.evaluate_de_casteljau(t), atol=1e-10)
        np.testing.assert_allclose(st.velocity_enu_m_s, v.evaluate_de_casteljau(t), atol=1e-10)
        np.testing.assert_allclose(st.acceleration_enu_m_s2, a.evaluate_de_casteljau(t), atol=1e-10)


def test_fleet_states_per_vehicle_virtual_times() -> None:
    trajs = {1: make(6, 10), 2: make(7, 6), 3: make(8, 12)}
    fleet = FleetTrajectories(trajs)
    assert fleet.vehicle_ids == (1, 2, 3) and len(fleet) == 3
    gammas = np.array([2.0, -1.0, 25.0])
    st = fleet.states(gammas)
    for row, (vid, g) in enumerate(zip(fleet.vehicle_ids, gammas, strict=True)):
        ref = trajs[vid].state(float(g))
        np.testing.assert_allclose(st.position_enu_m[row], ref.position_enu_m, atol=1e-10)
        np.testing.assert_allclose(st.velocity_enu_m_s[row], ref.velocity_enu_m_s, atol=1e-10)
        np.testing.assert_allclose(
            st.acceleration_enu_m_s2[row], ref.acceleration_enu_m_s2, atol=1e-10
        )
    shared = fleet.states(4.0)
    np.testing.assert_allclose(shared.position_enu_m[2], trajs[3].position(4.0), atol=1e-10)
    with pytest.raises(ValueError, match="virtual times"):
        fleet.states(np.zeros(2))


def test_fleet_positions_at_common_instants() -> None:
    trajs = {4: make(9), 5: make(10, 5)}
    fleet = FleetTrajectories(trajs)
    t = np.linspace(-1.0, T_F + 1.0, 50)
    pos = fleet.positions(t)
    assert pos.shape == (50, 2, 3)
    np.testing.assert_allclose(pos[:, 0], trajs[4].position(t), atol=1e-10)
    np.testing.assert_allclose(pos[:, 1], trajs[5].position(t), atol=1e-10)
    assert fleet[5] is trajs[5]
    with pytest.raises(KeyError, match="no trajectory for vehicle 9"):
        fleet[9]


def test_fleet_requires_a_common_t_f() -> None:
    a = make(11)
    b = Trajectory(BezierCurve(np.zeros((3, 3)), 0.0, 10.0))
    with pytest.raises(ValueError, match="share t_f"):
        FleetTrajectories({1: a, 2: b})


def test_invalid_trajectories_are_rejected() -> None:
    with pytest.raises(ValueError, match="R³"):
        Trajectory(BezierCurve(np.zeros((3, 2)), 0.0, 1.0))
    with pytest.raises(ValueError, match=r"\[0, t_f\]"):
        Trajectory(BezierCurve(np.zeros((3, 3)), 1.0, 2.0))


def test_length_of_a_straight_trajectory() -> None:
    tr = Trajectory(
        BezierCurve(np.array([[0.0, 0.0, 10.0], [0.0, 150.0, 10.0]]), 0.0, T_F).elevate(9)
    )
    assert tr.length_m() == pytest.approx(150.0, abs=1e-6)
