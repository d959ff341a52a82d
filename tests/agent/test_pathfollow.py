"""Path-following controller: feed-forward algebra, the geometric rates law, convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcpf_core.scenario import load_scenario
from tcpf_core.setpoints import PositionMask
from tcpf_gcs.agent.pathfollow import (
    PathFollowingGains,
    Reference,
    position_setpoint,
    rates_setpoint,
    reference_from_trajectory,
)

LEVEL = (1.0, 0.0, 0.0, 0.0)


def test_feed_forward_is_the_chain_rule() -> None:
    """v_d = ṗ_d γ̇ and a_d = p̈_d γ̇² + ṗ_d γ̈, checked by differentiating p_d(γ(t))."""
    sc = load_scenario("scenarios/paper_5quad.toml")
    from tcpf_core.trajectories import Trajectory

    traj = Trajectory.from_config(sc.trajectory(2), sc.mission.t_f_s)

    def gamma(t: float) -> float:  # a smooth, non-trivial virtual time
        return 0.9 * t + 0.05 * math.sin(2 * t)

    t, h = 7.0, 1e-4
    g, gd = gamma(t), (gamma(t + h) - gamma(t - h)) / (2 * h)
    gdd = (gamma(t + h) - 2 * gamma(t) + gamma(t - h)) / h**2
    ds = traj.state(g)
    ref = reference_from_trajectory(
        tuple(ds.position_enu_m),
        tuple(ds.velocity_enu_m_s),
        tuple(ds.acceleration_enu_m_s2),
        gd,
        gdd,
        0.0,
    )
    p = [traj.position(gamma(t + k * h)) for k in (-1, 0, 1)]
    v_num = (p[2] - p[0]) / (2 * h)
    a_num = (p[2] - 2 * p[1] + p[0]) / h**2
    assert np.allclose(ref.velocity_ned_m_s, v_num, atol=1e-6)
    assert np.allclose(ref.accel_ned_m_s2, a_num, atol=1e-3)


def test_position_setpoint_masks() -> None:
    ref = Reference((1.0, 2.0, -3.0), (4.0, 5.0, 6.0), (0.1, 0.2, 0.3), 0.5)
    sp = position_setpoint(ref)
    assert sp.type_mask == PositionMask.YAW_RATE_IGNORE
    assert sp.position_ned_m == (1.0, 2.0, -3.0) and sp.yaw_rad == 0.5


def test_rates_law_at_equilibrium_is_hover() -> None:
    ref = Reference((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    sp = rates_setpoint(ref, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), LEVEL, PathFollowingGains(), 0.42)
    assert sp.thrust == pytest.approx(0.42)
    assert np.allclose(sp.body_rates_rad_s, 0.0, atol=1e-12)
    assert sp.q_wxyz is None


@settings(max_examples=200, deadline=None)
@given(dx=st.floats(-3, 3), dy=st.floats(-3, 3), dz=st.floats(-3, 3), yaw=st.floats(-3.1, 3.1))
def test_rates_law_turns_towards_the_reference(dx, dy, dz, yaw) -> None:
    """From a level hover, the commanded rates tilt the thrust towards the position error and
    the thrust rises when the reference is above (down is negative)."""
    ref = Reference((dx, dy, -10.0 + dz), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw)
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))  # level, at the reference yaw
    sp = rates_setpoint(ref, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), q, PathFollowingGains(), 0.5)
    p, qrate, _r = sp.body_rates_rad_s
    # Body axes at this yaw: forward = (cos, sin), right = (−sin, cos) in (north, east).
    fwd = dx * math.cos(yaw) + dy * math.sin(yaw)
    right = -dx * math.sin(yaw) + dy * math.cos(yaw)
    if abs(fwd) > 0.1:
        assert math.copysign(1, -qrate) == math.copysign(1, fwd)  # pitch down to go forward
    if abs(right) > 0.1:
        assert math.copysign(1, p) == math.copysign(1, right)  # roll right to go right
    if abs(dz) > 0.1 and abs(dx) + abs(dy) < 0.05:
        assert (sp.thrust > 0.5) == (dz < 0)
    assert 0.0 <= sp.thrust <= 1.0


def test_tilt_is_limited() -> None:
    g = PathFollowingGains(max_tilt_deg=20.0)
    ref = Reference((100.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    sp = rates_setpoint(ref, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), LEVEL, g, 0.5)
    # Thrust along body z at level attitude: cos(tilt) share of the tilted command.
    assert sp.thrust == pytest.approx(0.5, rel=0.02)
    assert abs(sp.body_rates_rad_s[1]) <= g.max_rate_rad_s


def test_gains_validation() -> None:
    with pytest.raises(ValueError, match="max_tilt_deg"):
        PathFollowingGains(max_tilt_deg=95.0)
    with pytest.raises(ValueError, match="k_velocity_1_s"):
        PathFollowingGains(k_velocity_1_s=0.0)
