"""The path-following controller: drive e_PF = p − p_d(γ) to zero, with γ's feed-forward.

The desired point moves along the trajectory with the virtual time γ(t), so its time
derivatives carry the coordination state:

    v_d = ṗ_d(γ)·γ̇,    a_d = p̈_d(γ)·γ̇² + ṗ_d(γ)·γ̈.

Two outputs, both pure functions of (reference, vehicle state, gains):

* :func:`position_setpoint` — position + velocity + acceleration feed-forward
  (SET_POSITION_TARGET_LOCAL_NED): the autopilot's own cascaded controllers close the loop;
  this is what most teams fly.
* :func:`rates_setpoint` — body rates + collective thrust (SET_ATTITUDE_TARGET), the paper's
  interface: a geometric controller on SO(3) in the spirit of Cichella et al. (2013) and
  Lee, Leok & McClamroch (2010). The commanded acceleration a_c = a_d − K_p e_p − K_v e_v sets
  the thrust direction; yaw sets the rest of the desired attitude R_d; body rates are
    ω = −K_R·vee(R_dᵀR − RᵀR_d)/2 + ω_ff, and the collective thrust is the projection of
  a_c − g on the body z axis, normalised by the vehicle's hover thrust (PX4's MPC_THR_HOVER),
  so the controller needs no mass or thrust model of the vehicle.

Everything here is in the vehicle's LOCAL_NED frame (north, east, down); the agent converts the
scenario-ENU trajectory into it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tcpf_core.agent_config import PathFollowingGains
from tcpf_core.setpoints import AttitudeTarget, PositionTarget

__all__ = [
    "GRAVITY_M_S2",
    "PathFollowingGains",
    "Reference",
    "position_setpoint",
    "position_setpoint_from_trajectory",
    "rates_setpoint",
    "reference_from_trajectory",
]

GRAVITY_M_S2 = 9.80665

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Reference:
    """The desired point and its time derivatives, LOCAL_NED of the vehicle."""

    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    accel_ned_m_s2: Vec3
    yaw_rad: float


def _feed_forward(
    pd_dot: Vec3, pd_ddot: Vec3, gamma_dot: float, gamma_ddot: float, max_accel_m_s2: float
) -> tuple[Vec3, Vec3]:
    """v_d = ṗ_d γ̇ and a_d = p̈_d γ̇² + ṗ_d γ̈, a_d limited to ``max_accel_m_s2`` in norm."""
    v = (pd_dot[0] * gamma_dot, pd_dot[1] * gamma_dot, pd_dot[2] * gamma_dot)
    g2 = gamma_dot * gamma_dot
    a = (
        pd_ddot[0] * g2 + pd_dot[0] * gamma_ddot,
        pd_ddot[1] * g2 + pd_dot[1] * gamma_ddot,
        pd_ddot[2] * g2 + pd_dot[2] * gamma_ddot,
    )
    norm = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if norm > max_accel_m_s2:
        k = max_accel_m_s2 / norm
        a = (a[0] * k, a[1] * k, a[2] * k)
    return v, a


def reference_from_trajectory(
    p_d_ned_m: Vec3,
    pd_dot_ned: Vec3,
    pd_ddot_ned: Vec3,
    gamma_dot: float,
    gamma_ddot: float,
    yaw_rad: float,
    max_accel_m_s2: float = math.inf,
) -> Reference:
    """The reference of a trajectory sampled at γ, with v_d = ṗ_d γ̇, a_d = p̈_d γ̇² + ṗ_d γ̈.

    ``pd_dot_ned``/``pd_ddot_ned`` are the derivatives of p_d with respect to its own time t_d.
    The acceleration feed-forward is limited to ``max_accel_m_s2`` in norm: a transient of γ̈
    (a neighbour reappearing, a pace step) must not command what no quadrotor can fly.
    """
    v, a = _feed_forward(pd_dot_ned, pd_ddot_ned, gamma_dot, gamma_ddot, max_accel_m_s2)
    return Reference(p_d_ned_m, v, a, yaw_rad)


def position_setpoint(ref: Reference) -> PositionTarget:
    """Position + velocity + acceleration feed-forward + yaw (SET_POSITION_TARGET_LOCAL_NED)."""
    return PositionTarget(
        position_ned_m=ref.position_ned_m,
        velocity_ned_m_s=ref.velocity_ned_m_s,
        accel_ned_m_s2=ref.accel_ned_m_s2,
        yaw_rad=ref.yaw_rad,
    )


def position_setpoint_from_trajectory(
    p_d_ned_m: Vec3,
    pd_dot_ned: Vec3,
    pd_ddot_ned: Vec3,
    gamma_dot: float,
    gamma_ddot: float,
    yaw_rad: float,
    max_accel_m_s2: float = math.inf,
) -> PositionTarget:
    """``position_setpoint(reference_from_trajectory(...))`` without the intermediate
    :class:`Reference`: the agent's call at 50 Hz (the same floats, by the same operations;
    ``tests/agent/test_pathfollow.py``)."""
    v, a = _feed_forward(pd_dot_ned, pd_ddot_ned, gamma_dot, gamma_ddot, max_accel_m_s2)
    return PositionTarget(
        position_ned_m=p_d_ned_m, velocity_ned_m_s=v, accel_ned_m_s2=a, yaw_rad=yaw_rad
    )


def _rotate(q: tuple[float, float, float, float], v: Vec3) -> Vec3:
    """Rotate body vector v into NED with the unit quaternion q = (w, x, y, z) (body → NED)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec × v ; v' = v + w t + q_vec × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def _rotation_matrix(q: tuple[float, float, float, float]) -> tuple[Vec3, Vec3, Vec3]:
    """Columns (b1, b2, b3) of R (body FRD → NED)."""
    return _rotate(q, (1.0, 0.0, 0.0)), _rotate(q, (0.0, 1.0, 0.0)), _rotate(q, (0.0, 0.0, 1.0))


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _unit(a: Vec3) -> Vec3:
    n = math.sqrt(_dot(a, a))
    return (a[0] / n, a[1] / n, a[2] / n)


def rates_setpoint(
    ref: Reference,
    position_ned_m: Vec3,
    velocity_ned_m_s: Vec3,
    q_wxyz: tuple[float, float, float, float],
    gains: PathFollowingGains,
    hover_thrust: float,
) -> AttitudeTarget:
    """Body rates + collective thrust that drive the vehicle onto the moving reference.

    Parameters
    ----------
    ref
        Desired position, velocity, acceleration and yaw (LOCAL_NED).
    position_ned_m, velocity_ned_m_s, q_wxyz
        The vehicle's state (attitude body FRD → NED).
    gains
        Controller gains and limits.
    hover_thrust
        Normalised thrust that balances gravity (PX4's MPC_THR_HOVER), in (0, 1).
    """
    ep = tuple(position_ned_m[k] - ref.position_ned_m[k] for k in range(3))
    ev = tuple(velocity_ned_m_s[k] - ref.velocity_ned_m_s[k] for k in range(3))
    ac = [
        ref.accel_ned_m_s2[k] - gains.k_position_1_s2 * ep[k] - gains.k_velocity_1_s * ev[k]
        for k in range(3)
    ]
    # Limit the horizontal acceleration, then the tilt (thrust direction) of a_c − g.
    h = math.hypot(ac[0], ac[1])
    if h > gains.max_accel_m_s2:
        ac[0] *= gains.max_accel_m_s2 / h
        ac[1] *= gains.max_accel_m_s2 / h
    f = (ac[0], ac[1], ac[2] - GRAVITY_M_S2)  # specific thrust force, NED (points up: f_d < 0)
    if f[2] > -0.2 * GRAVITY_M_S2:  # never command thrust downwards or near zero
        f = (f[0], f[1], -0.2 * GRAVITY_M_S2)
    tilt_max = math.radians(gains.max_tilt_deg)
    horiz = math.hypot(f[0], f[1])
    if horiz > -f[2] * math.tan(tilt_max):
        s = -f[2] * math.tan(tilt_max) / horiz
        f = (f[0] * s, f[1] * s, f[2])
    b3d = _unit((-f[0], -f[1], -f[2]))  # body z (down) points against the thrust
    b1c = (math.cos(ref.yaw_rad), math.sin(ref.yaw_rad), 0.0)
    b2d = _unit(_cross(b3d, b1c))
    b1d = _cross(b2d, b3d)
    b1, b2, b3 = _rotation_matrix(q_wxyz)
    # e_R = vee(R_dᵀR − RᵀR_d)/2, with (R_dᵀR)_ij = b_i^d · b_j.
    rd = (b1d, b2d, b3d)
    r = (b1, b2, b3)
    m = [[_dot(rd[i], r[j]) for j in range(3)] for i in range(3)]
    e_r = (
        0.5 * (m[2][1] - m[1][2]),
        0.5 * (m[0][2] - m[2][0]),
        0.5 * (m[1][0] - m[0][1]),
    )
    lim = gains.max_rate_rad_s
    rates = tuple(max(-lim, min(lim, -gains.k_attitude_1_s * e)) for e in e_r)
    # Collective thrust: the component of the desired specific force along the body thrust axis.
    thrust_accel = -_dot(f, b3)
    thrust = max(0.0, min(1.0, hover_thrust * thrust_accel / GRAVITY_M_S2))
    return AttitudeTarget(
        thrust=thrust,
        q_wxyz=None,
        body_rates_rad_s=(float(rates[0]), float(rates[1]), float(rates[2])),
    )
