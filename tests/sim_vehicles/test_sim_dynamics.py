"""The rigid-body model: analytic cases, conservation laws, RK4 order, ground, batching."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_vehicles.dynamics import (
    GRAVITY_M_S2,
    BatchedDynamics,
    RigidBodyState,
    derivative,
    hover_rotor_speed_rad_s,
    hover_thrust_fraction,
    model_constants,
    rotor_layout,
    step,
    step_flat,
)
from sim_vehicles.rotations import quat_from_euler, quat_normalize, rotate
from tcpf_core.vehicle_model import QuadrotorParams

DT = 1.0 / 400.0
DRAGLESS = QuadrotorParams(linear_drag_n_s_m=(0.0, 0.0, 0.0), rotor_drag_coeff_s=0.0)
ASYM = QuadrotorParams(
    inertia_kg_m2=(0.021, 0.034, 0.057), linear_drag_n_s_m=(0, 0, 0), rotor_drag_coeff_s=0
)


def run(x, cmd, params, seconds, dt=DT, wind=(0.0, 0.0, 0.0)):
    c = model_constants(params)
    for _ in range(round(seconds / dt)):
        x = step_flat(x, cmd, wind, dt, c)
    return x


def test_free_fall_is_exact_without_drag() -> None:
    x0 = RigidBodyState(position_ned_m=(1.0, 2.0, -100.0), velocity_ned_m_s=(3.0, 0.0, 0.0))
    x = run(x0.to_flat(), (0.0,) * 4, DRAGLESS, 2.0)
    t = 2.0
    assert x[0] == pytest.approx(1.0 + 3.0 * t, abs=1e-9)
    assert x[2] == pytest.approx(-100.0 + 0.5 * GRAVITY_M_S2 * t * t, abs=1e-9)
    assert x[5] == pytest.approx(GRAVITY_M_S2 * t, abs=1e-9)


def test_free_fall_conserves_mechanical_energy() -> None:
    m = DRAGLESS.mass_kg
    x0 = RigidBodyState(position_ned_m=(0.0, 0.0, -200.0), velocity_ned_m_s=(2.0, -1.0, -5.0))
    # Potential energy m g h with the height h = -down.
    e0 = 0.5 * m * (4 + 1 + 25) + m * GRAVITY_M_S2 * 200.0
    x = run(x0.to_flat(), (0.0,) * 4, DRAGLESS, 3.0)
    e = 0.5 * m * (x[3] ** 2 + x[4] ** 2 + x[5] ** 2) - m * GRAVITY_M_S2 * x[2]
    assert e == pytest.approx(e0, rel=1e-9)


def test_hover_speed_is_an_equilibrium() -> None:
    p = QuadrotorParams()
    w = hover_rotor_speed_rad_s(p)
    assert 4 * p.thrust_coeff_n_s2 * w * w == pytest.approx(p.mass_kg * GRAVITY_M_S2)
    assert hover_thrust_fraction(p) == pytest.approx((w / p.rotor_speed_max_rad_s) ** 2)
    x0 = RigidBodyState(position_ned_m=(0.0, 0.0, -10.0), rotor_speeds_rad_s=(w,) * 4)
    d = derivative(x0.to_flat(), (w,) * 4, (0.0, 0.0, 0.0), model_constants(p))
    assert max(abs(v) for v in d) < 1e-12
    x = run(x0.to_flat(), (w,) * 4, p, 10.0)
    assert max(abs(a - b) for a, b in zip(x, x0.to_flat(), strict=True)) < 1e-9


def test_torque_free_rotation_conserves_angular_momentum_and_energy() -> None:
    inertia = np.array(ASYM.inertia_kg_m2)
    q0 = quat_from_euler(0.3, -0.2, 1.0)
    w0 = (3.0, 0.4, 1.5)  # not about a principal axis: the body tumbles
    x0 = RigidBodyState(position_ned_m=(0.0, 0.0, -1e4), q_wxyz=q0, rates_frd_rad_s=w0)

    def invariants(x):
        q = (x[6], x[7], x[8], x[9])
        w = np.array(x[10:13])
        return np.array(rotate(q, tuple(inertia * w))), 0.5 * float(w @ (inertia * w))

    l0, e0 = invariants(x0.to_flat())
    x = run(x0.to_flat(), (0.0,) * 4, ASYM, 5.0)
    l1, e1 = invariants(x)
    assert np.linalg.norm(l1 - l0) < 1e-7 * np.linalg.norm(l0)
    assert e1 == pytest.approx(e0, rel=1e-7)
    assert np.linalg.norm(np.array(x[10:13]) - w0) > 0.1  # and it did tumble


def test_rk4_converges_with_fourth_order() -> None:
    p = QuadrotorParams()
    w = hover_rotor_speed_rad_s(p)
    cmd = (w * 1.05, w * 0.97, w * 1.02, w * 0.99)  # climb, roll, pitch and yaw at once
    x0 = RigidBodyState(position_ned_m=(0.0, 0.0, -50.0), rotor_speeds_rad_s=(w,) * 4).to_flat()
    ref = np.array(run(x0, cmd, p, 1.0, dt=1.0 / 6400.0, wind=(2.0, -1.0, 0.5)))
    errs = [
        np.max(np.abs(np.array(run(x0, cmd, p, 1.0, dt=h, wind=(2.0, -1.0, 0.5))) - ref))
        for h in (1.0 / 200.0, 1.0 / 400.0)
    ]
    assert 10.0 < errs[0] / errs[1] < 22.0  # 2^4 = 16


def test_motor_lag_is_first_order() -> None:
    p = QuadrotorParams()
    x0 = RigidBodyState(position_ned_m=(0.0, 0.0, -1e4)).to_flat()
    x = run(x0, (500.0, 600.0, 700.0, 800.0), p, 0.05)
    f = 1.0 - math.exp(-0.05 / p.motor_time_constant_s)
    for got, target in zip(x[13:17], (500.0, 600.0, 700.0, 800.0), strict=True):
        assert got == pytest.approx(target * f, rel=1e-6)


def test_rotor_commands_are_clamped() -> None:
    p = QuadrotorParams()
    x0 = RigidBodyState(position_ned_m=(0.0, 0.0, -1e4)).to_flat()
    x = run(x0, (1e6, -5.0, 1e6, -5.0), p, 1.0)
    assert x[13] == pytest.approx(p.rotor_speed_max_rad_s, rel=1e-9)
    assert x[14] == pytest.approx(0.0, abs=1e-9)


def test_torques_have_the_frd_signs() -> None:
    p = QuadrotorParams()
    c = model_constants(p)
    w = hover_rotor_speed_rad_s(p)
    x = RigidBodyState(rotor_speeds_rad_s=(w,) * 4).to_flat()
    lay = rotor_layout(p.arm_length_m)
    right = tuple(w * (1.1 if y > 0 else 1.0) for _, y, _ in lay)
    front = tuple(w * (1.1 if xx > 0 else 1.0) for xx, _, _ in lay)
    ccw = tuple(w * (1.1 if s > 0 else 1.0) for _, _, s in lay)
    assert derivative(x[:13] + right, right, (0, 0, 0), c)[10] < 0  # right side up: roll left
    assert derivative(x[:13] + front, front, (0, 0, 0), c)[11] > 0  # front up: pitch up
    assert derivative(x[:13] + ccw, ccw, (0, 0, 0), c)[12] > 0  # CCW rotors yaw the body right


def test_drag_opposes_airspeed_and_wind_drives_the_vehicle() -> None:
    p = QuadrotorParams()
    c = model_constants(p)
    w = hover_rotor_speed_rad_s(p)
    x = RigidBodyState(rotor_speeds_rad_s=(w,) * 4).to_flat()
    d = derivative(x, (w,) * 4, (5.0, 0.0, 0.0), c)  # 5 m/s wind from the south
    k = p.linear_drag_n_s_m[0] + p.rotor_drag_coeff_s * 4 * w
    assert d[3] == pytest.approx(k * 5.0 / p.mass_kg, rel=1e-12)
    assert d[4] == pytest.approx(0.0, abs=1e-12)


def test_ground_contact_no_tunnelling_and_rest() -> None:
    p = QuadrotorParams()
    c = model_constants(p)
    w = hover_rotor_speed_rad_s(p)
    # A hard impact: 30 m/s down from 1 m, rotors stopped.
    x = RigidBodyState(
        position_ned_m=(0.0, 0.0, -1.0),
        velocity_ned_m_s=(2.0, 0.0, 30.0),
        q_wxyz=quat_from_euler(0.2, 0.1, 0.7),
    ).to_flat()
    for _ in range(400):
        x = step_flat(x, (0.0,) * 4, (0.0, 0.0, 0.0), DT, c)
        assert x[2] <= 0.0
    assert x[2] == 0.0 and x[3:6] == (0.0, 0.0, 0.0) and x[10:13] == (0.0, 0.0, 0.0)
    assert math.isclose(2 * math.atan2(x[9], x[6]), 0.7, abs_tol=1e-9)  # level, heading kept
    # Thrust below the weight: stays put with zero velocity.
    for _ in range(800):
        x = step_flat(x, (0.95 * w,) * 4, (0.0, 0.0, 0.0), DT, c)
        assert x[2] == 0.0 and x[5] == 0.0
    # Thrust above the weight: lifts off.
    x = run(x, (1.05 * w,) * 4, p, 1.0)
    assert x[2] < -0.05 and x[5] < 0.0


def test_dataclass_step_equals_flat_step() -> None:
    p = QuadrotorParams()
    q = quat_from_euler(0.1, 0.2, 0.3)
    s = RigidBodyState((1, 2, -3), (0.5, -0.2, 0.1), q, (0.1, 0, 0.2), (700, 710, 720, 730))
    a = step(s, (800, 700, 750, 760), (1.0, 2.0, 0.0), DT, p)
    b = step_flat(s.to_flat(), (800, 700, 750, 760), (1.0, 2.0, 0.0), DT, model_constants(p))
    assert a.to_flat() == b
    assert RigidBodyState.from_flat(b) == a


state_component = st.floats(-3.0, 3.0, allow_nan=False)


@st.composite
def states(draw):
    q = quat_normalize(tuple(draw(st.floats(-1, 1)) for _ in range(4)) or (1, 0, 0, 0))
    if sum(abs(v) for v in q) < 1e-6:
        q = (1.0, 0.0, 0.0, 0.0)
    pos = (draw(state_component), draw(state_component), draw(st.floats(-5.0, 0.0)))
    vel = tuple(draw(st.floats(-15, 15)) for _ in range(3))
    rates = tuple(draw(state_component) for _ in range(3))
    rotors = tuple(draw(st.floats(0.0, 1100.0)) for _ in range(4))
    return (*pos, *vel, *q, *rates, *rotors)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(states(), min_size=1, max_size=12),
    st.lists(st.tuples(*[st.floats(-100.0, 1300.0)] * 4), min_size=12, max_size=12),
    st.lists(st.tuples(*[st.floats(-10.0, 10.0)] * 3), min_size=12, max_size=12),
)
def test_batched_equals_scalar(xs, cmds, winds) -> None:
    p = QuadrotorParams()
    c = model_constants(p)
    n = len(xs)
    batch = BatchedDynamics(p)
    x = np.array(xs)
    u = np.array(cmds[:n])
    w = np.array(winds[:n])
    for _ in range(5):
        got = batch.step(x, u, w, DT)
        want = np.array([step_flat(tuple(x[k]), tuple(u[k]), tuple(w[k]), DT, c) for k in range(n)])
        assert np.max(np.abs(got - want) / (1.0 + np.abs(want))) < 1e-12
        x = want
