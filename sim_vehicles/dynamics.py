"""6-DoF rigid-body quadrotor: four rotors with first-order lag, drag, gravity, ground contact.

State (17 floats, :data:`STATE_SIZE`), in the vehicle's own LOCAL_NED frame whose origin is
the vehicle's spawn point on flat ground (down = 0 is the ground):

=========  ===========================================================================
index      meaning
=========  ===========================================================================
0:3        position (north, east, down), m
3:6        velocity NED, m/s
6:10       attitude quaternion (w, x, y, z), body FRD → NED
10:13      body rates (roll, pitch, yaw) FRD, rad/s
13:17      rotor speeds, rad/s (PX4 quad-X order: front-right, rear-left, front-left,
           rear-right; rotors 1 and 2 spin counter-clockwise seen from above)
=========  ===========================================================================

Model. Rotor ``i`` produces thrust ``T_i = k_T Ω_i²`` along body −z and a reaction torque
``s_i k_M T_i`` about body z (``s_i = +1`` counter-clockwise). Rotor speed follows its
command with a first-order lag ``Ω̇ = (Ω_cmd − Ω)/τ_m``. Aerodynamic drag acts on the
airspeed ``v − w`` (``w`` the wind): a linear body-axis drag and the induced rotor drag
``−k_D (Σ Ω_i) v_air,xy`` in the rotor plane. Gravity is 9.80665 m/s² down. Rotor inertia
(gyroscopic and reaction torques of rotor acceleration) is neglected.

Integration is classical fixed-step RK4 (4th order) with rotor commands and wind held
over the step, then the quaternion is renormalised and ground contact applied: a vehicle
whose step ends below the ground (down > 0) is put back on it at rest (zero velocity and
rates, roll and pitch levelled, heading kept), which is an inelastic contact with enough
friction to hold it; it lifts off as soon as its thrust exceeds its weight.

:func:`step_flat` is the hot path (tuples of floats, ~10 µs per step); :func:`step` is the
same on :class:`RigidBodyState`; :class:`BatchedDynamics` steps many vehicles sharing one
model at once with numpy and agrees with :func:`step_flat` to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from sim_vehicles.rotations import Quat, Vec3, quat_to_euler
from tcpf_core.vehicle_model import QuadrotorParams

__all__ = [
    "GRAVITY_M_S2",
    "STATE_SIZE",
    "BatchedDynamics",
    "ModelConstants",
    "RigidBodyState",
    "derivative",
    "hover_rotor_speed_rad_s",
    "hover_thrust_fraction",
    "model_constants",
    "rotor_layout",
    "step",
    "step_flat",
]

GRAVITY_M_S2 = 9.80665
"""Standard gravity, m/s²."""

STATE_SIZE = 17
"""Length of the flat state vector."""

Rotors4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class RigidBodyState:
    """The state of one quadrotor (see the module docstring for frames)."""

    position_ned_m: Vec3 = (0.0, 0.0, 0.0)
    """Position in the vehicle's LOCAL_NED frame, m."""
    velocity_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    """Velocity in NED, m/s."""
    q_wxyz: Quat = (1.0, 0.0, 0.0, 0.0)
    """Attitude quaternion, body FRD → NED."""
    rates_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)
    """Body angular velocity (roll, pitch, yaw rates), rad/s."""
    rotor_speeds_rad_s: Rotors4 = (0.0, 0.0, 0.0, 0.0)
    """Rotor speeds, rad/s, PX4 quad-X order."""

    def to_flat(self) -> tuple[float, ...]:
        """The 17-float state vector."""
        return (
            *self.position_ned_m,
            *self.velocity_ned_m_s,
            *self.q_wxyz,
            *self.rates_frd_rad_s,
            *self.rotor_speeds_rad_s,
        )

    @classmethod
    def from_flat(cls, x: tuple[float, ...] | NDArray[np.float64]) -> RigidBodyState:
        """Build from a 17-float state vector."""
        f = [float(v) for v in x]
        if len(f) != STATE_SIZE:
            raise ValueError(f"a state vector has {STATE_SIZE} entries, got {len(f)}")
        return cls(
            (f[0], f[1], f[2]),
            (f[3], f[4], f[5]),
            (f[6], f[7], f[8], f[9]),
            (f[10], f[11], f[12]),
            (f[13], f[14], f[15], f[16]),
        )

    @property
    def euler_rad(self) -> Vec3:
        """(roll, pitch, yaw), rad."""
        return quat_to_euler(self.q_wxyz)


def rotor_layout(arm_length_m: float) -> tuple[tuple[float, float, float], ...]:
    """``(x_m, y_m, spin)`` of each rotor, body FRD, PX4 quad-X order (spin +1 = CCW)."""
    a = arm_length_m / math.sqrt(2.0)
    return ((a, a, 1.0), (-a, -a, 1.0), (a, -a, -1.0), (-a, a, -1.0))


@dataclass(frozen=True, slots=True)
class ModelConstants:
    """Quantities of :class:`QuadrotorParams` precomputed for the integrator."""

    mass_kg: float
    inertia_kg_m2: Vec3
    thrust_coeff: float
    torque_coeff_m: float
    rotor_x_m: Rotors4
    rotor_y_m: Rotors4
    rotor_spin: Rotors4
    inv_tau_s: float
    drag_n_s_m: Vec3
    rotor_drag: float
    rotor_speed_max_rad_s: float
    arm_xy_m: float
    """|x| = |y| of every rotor in the quad-X layout, m."""
    inv_inertia: Vec3
    """1 / inertia per axis."""
    gyro_coupling: Vec3
    """(Iz − Iy, Ix − Iz, Iy − Ix): ω × Iω = (c_x q r, c_y r p, c_z p q)."""
    rk4: tuple[float, ...]
    """The coefficients of :func:`step_flat`, mass and inertia folded in: ``(k_T/m,
    −d_x/m, −d_y/m, −d_z/m, −k_D/m, a k_T/I_x, a k_T/I_y, k_M k_T/I_z, g_x/I_x, g_y/I_y,
    g_z/I_z, 1/τ_m)`` with ``d`` the linear drag, ``a`` :attr:`arm_xy_m` and ``g``
    :attr:`gyro_coupling`."""


@lru_cache(maxsize=64)
def model_constants(params: QuadrotorParams) -> ModelConstants:
    """The :class:`ModelConstants` of a parameter set (cached: params are frozen)."""
    lay = rotor_layout(params.arm_length_m)
    ix, iy, iz = (float(v) for v in params.inertia_kg_m2)
    kt, m, ax = params.thrust_coeff_n_s2, params.mass_kg, lay[0][0]
    dg = tuple(float(v) for v in params.linear_drag_n_s_m)
    return ModelConstants(
        mass_kg=params.mass_kg,
        inertia_kg_m2=tuple(float(v) for v in params.inertia_kg_m2),  # type: ignore[arg-type]
        thrust_coeff=params.thrust_coeff_n_s2,
        torque_coeff_m=params.torque_coeff_m,
        rotor_x_m=tuple(r[0] for r in lay),  # type: ignore[arg-type]
        rotor_y_m=tuple(r[1] for r in lay),  # type: ignore[arg-type]
        rotor_spin=tuple(r[2] for r in lay),  # type: ignore[arg-type]
        inv_tau_s=1.0 / params.motor_time_constant_s,
        drag_n_s_m=tuple(float(v) for v in params.linear_drag_n_s_m),  # type: ignore[arg-type]
        rotor_drag=params.rotor_drag_coeff_s,
        rotor_speed_max_rad_s=params.rotor_speed_max_rad_s,
        arm_xy_m=lay[0][0],
        inv_inertia=(1.0 / ix, 1.0 / iy, 1.0 / iz),
        gyro_coupling=(iz - iy, ix - iz, iy - ix),
        rk4=(
            kt / m,
            -dg[0] / m,
            -dg[1] / m,
            -dg[2] / m,
            -params.rotor_drag_coeff_s / m,
            ax * kt / ix,
            ax * kt / iy,
            params.torque_coeff_m * kt / iz,
            (iz - iy) / ix,
            (ix - iz) / iy,
            (iy - ix) / iz,
            1.0 / params.motor_time_constant_s,
        ),
    )


def hover_rotor_speed_rad_s(params: QuadrotorParams) -> float:
    """Rotor speed at which four rotors carry the weight, rad/s."""
    return math.sqrt(params.mass_kg * GRAVITY_M_S2 / (4.0 * params.thrust_coeff_n_s2))


def hover_thrust_fraction(params: QuadrotorParams) -> float:
    """Hover thrust as a fraction of the maximum total thrust (PX4's ``MPC_THR_HOVER``)."""
    t_max = 4.0 * params.thrust_coeff_n_s2 * params.rotor_speed_max_rad_s**2
    return params.mass_kg * GRAVITY_M_S2 / t_max


def derivative(
    x: tuple[float, ...], omega_cmd: Rotors4, wind_ned: Vec3, c: ModelConstants
) -> tuple[float, ...]:
    """Time derivative of the flat state ``x`` (see the module docstring)."""
    (_, _, _, vn, ve, vd, qw, qx, qy, qz, p, q, r, o1, o2, o3, o4) = x
    kt = c.thrust_coeff
    t1 = kt * o1 * o1
    t2 = kt * o2 * o2
    t3 = kt * o3 * o3
    t4 = kt * o4 * o4
    thrust = t1 + t2 + t3 + t4
    rx = c.rotor_x_m
    ry = c.rotor_y_m
    sp = c.rotor_spin
    tau_x = -(ry[0] * t1 + ry[1] * t2 + ry[2] * t3 + ry[3] * t4)
    tau_y = rx[0] * t1 + rx[1] * t2 + rx[2] * t3 + rx[3] * t4
    tau_z = c.torque_coeff_m * (sp[0] * t1 + sp[1] * t2 + sp[2] * t3 + sp[3] * t4)

    # Rotation matrix R(q), body -> NED.
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)

    # Airspeed in body axes (R^T v_air).
    an = vn - wind_ned[0]
    ae = ve - wind_ned[1]
    ad = vd - wind_ned[2]
    bu = r00 * an + r10 * ae + r20 * ad
    bv = r01 * an + r11 * ae + r21 * ad
    bw = r02 * an + r12 * ae + r22 * ad
    kd = c.rotor_drag * (o1 + o2 + o3 + o4)
    dg = c.drag_n_s_m
    fx = -(dg[0] + kd) * bu
    fy = -(dg[1] + kd) * bv
    fz = -dg[2] * bw - thrust
    inv_m = 1.0 / c.mass_kg
    dvn = (r00 * fx + r01 * fy + r02 * fz) * inv_m
    dve = (r10 * fx + r11 * fy + r12 * fz) * inv_m
    dvd = (r20 * fx + r21 * fy + r22 * fz) * inv_m + GRAVITY_M_S2

    ix, iy, iz = c.inertia_kg_m2
    dp = (tau_x - (q * iz * r - r * iy * q)) / ix
    dq = (tau_y - (r * ix * p - p * iz * r)) / iy
    dr = (tau_z - (p * iy * q - q * ix * p)) / iz

    dqw = -0.5 * (qx * p + qy * q + qz * r)
    dqx = 0.5 * (qw * p + qy * r - qz * q)
    dqy = 0.5 * (qw * q - qx * r + qz * p)
    dqz = 0.5 * (qw * r + qx * q - qy * p)

    it = c.inv_tau_s
    return (
        vn,
        ve,
        vd,
        dvn,
        dve,
        dvd,
        dqw,
        dqx,
        dqy,
        dqz,
        dp,
        dq,
        dr,
        (omega_cmd[0] - o1) * it,
        (omega_cmd[1] - o2) * it,
        (omega_cmd[2] - o3) * it,
        (omega_cmd[3] - o4) * it,
    )


def step_flat(
    x: tuple[float, ...], omega_cmd: Rotors4, wind_ned: Vec3, dt_s: float, c: ModelConstants
) -> tuple[float, ...]:
    """One RK4 step of the flat state, then quaternion renormalisation and ground contact.

    The arithmetic is :func:`derivative` at the four RK4 stages, unrolled on local floats and
    specialised to the quad-X layout: the position does not enter the derivative, so stages
    carry 14 values; the rotation matrix is built from doubled quaternion products (exactly
    the products of :func:`derivative`); the mass and the inertia are folded into the force
    and torque coefficients (:attr:`ModelConstants.rk4`); and the motor lag, linear with the
    command held over the step, has its RK4 stage values in closed form (the same
    polynomial in ``dt/τ`` the four stages compute). The result equals the general form to
    rounding (tested against the previous implementation to 1e-9). :class:`BatchedDynamics`
    and :func:`derivative` are the general forms.

    Parameters
    ----------
    x
        The 17-float state.
    omega_cmd
        Commanded rotor speeds, rad/s (clamped to ``[0, rotor_speed_max_rad_s]``).
    wind_ned
        Wind velocity (the air's motion) in NED, m/s, held over the step.
    dt_s
        Step, s.
    c
        :func:`model_constants` of the vehicle.

    Returns
    -------
    tuple of float
        The 17-float state after the step.
    """
    w_max = c.rotor_speed_max_rad_s
    u1, u2, u3, u4 = omega_cmd
    u1 = 0.0 if u1 < 0.0 else (w_max if u1 > w_max else u1)
    u2 = 0.0 if u2 < 0.0 else (w_max if u2 > w_max else u2)
    u3 = 0.0 if u3 < 0.0 else (w_max if u3 > w_max else u3)
    u4 = 0.0 if u4 < 0.0 else (w_max if u4 > w_max else u4)
    wn, we, wd = wind_ned
    ktm, nd0, nd1, nd2, nkd, cp, cq, cr, gx, gy, gz, it = c.rk4
    g = GRAVITY_M_S2
    h = dt_s
    h2 = 0.5 * h
    h6 = h / 6.0

    (pn0, pe0, pd0, vn0, ve0, vd0, qw0, qx0, qy0, qz0, p0, q0, r0, o10, o20, o30, o40) = x
    # Motor lag: o' = (u - o)/tau with u held. The RK4 stages see o0 + c_k (u - o0).
    a2 = h2 * it
    a3 = a2 - a2 * a2
    a4 = 2.0 * (a2 - a3 * a2)
    af = h6 * it * (6.0 - 2.0 * a2 - 2.0 * a3 - a4)
    e1 = u1 - o10
    e2 = u2 - o20
    e3 = u3 - o30
    e4 = u4 - o40
    so0 = o10 + o20 + o30 + o40
    se = e1 + e2 + e3 + e4

    # Stage 1.
    vn = vn0
    ve = ve0
    vd = vd0
    qw = qw0
    qx = qx0
    qy = qy0
    qz = qz0
    p = p0
    q = q0
    r = r0
    s1 = o10 * o10
    s2 = o20 * o20
    s3 = o30 * o30
    s4 = o40 * o40
    x2, y2, z2 = qx + qx, qy + qy, qz + qz
    xx, yy, zz = qx * x2, qy * y2, qz * z2
    xy, xz, yz = qx * y2, qx * z2, qy * z2
    wx, wy, wz = qw * x2, qw * y2, qw * z2
    r00, r01, r02 = 1.0 - (yy + zz), xy - wz, xz + wy
    r10, r11, r12 = xy + wz, 1.0 - (xx + zz), yz - wx
    r20, r21, r22 = xz - wy, yz + wx, 1.0 - (xx + yy)
    an, ae, ad = vn - wn, ve - we, vd - wd
    k = nkd * so0
    fx = (nd0 + k) * (r00 * an + r10 * ae + r20 * ad)
    fy = (nd1 + k) * (r01 * an + r11 * ae + r21 * ad)
    fz = nd2 * (r02 * an + r12 * ae + r22 * ad) - ktm * (s1 + s2 + s3 + s4)
    dvn1 = r00 * fx + r01 * fy + r02 * fz
    dve1 = r10 * fx + r11 * fy + r12 * fz
    dvd1 = r20 * fx + r21 * fy + r22 * fz + g
    d21, d34 = s2 - s1, s3 - s4
    dp1 = cp * (d21 + d34) - gx * q * r
    dq1 = cq * (d34 - d21) - gy * r * p
    dr1 = cr * ((s1 + s2) - (s3 + s4)) - gz * p * q
    dqw1 = -0.5 * (qx * p + qy * q + qz * r)
    dqx1 = 0.5 * (qw * p + qy * r - qz * q)
    dqy1 = 0.5 * (qw * q - qx * r + qz * p)
    dqz1 = 0.5 * (qw * r + qx * q - qy * p)
    vn, ve, vd = vn0 + h2 * dvn1, ve0 + h2 * dve1, vd0 + h2 * dvd1
    qw = qw0 + h2 * dqw1
    qx = qx0 + h2 * dqx1
    qy = qy0 + h2 * dqy1
    qz = qz0 + h2 * dqz1
    p, q, r = p0 + h2 * dp1, q0 + h2 * dq1, r0 + h2 * dr1
    # Stage 2.
    o1 = o10 + a2 * e1
    o2 = o20 + a2 * e2
    o3 = o30 + a2 * e3
    o4 = o40 + a2 * e4
    s1 = o1 * o1
    s2 = o2 * o2
    s3 = o3 * o3
    s4 = o4 * o4
    x2, y2, z2 = qx + qx, qy + qy, qz + qz
    xx, yy, zz = qx * x2, qy * y2, qz * z2
    xy, xz, yz = qx * y2, qx * z2, qy * z2
    wx, wy, wz = qw * x2, qw * y2, qw * z2
    r00, r01, r02 = 1.0 - (yy + zz), xy - wz, xz + wy
    r10, r11, r12 = xy + wz, 1.0 - (xx + zz), yz - wx
    r20, r21, r22 = xz - wy, yz + wx, 1.0 - (xx + yy)
    an, ae, ad = vn - wn, ve - we, vd - wd
    k = nkd * (so0 + a2 * se)
    fx = (nd0 + k) * (r00 * an + r10 * ae + r20 * ad)
    fy = (nd1 + k) * (r01 * an + r11 * ae + r21 * ad)
    fz = nd2 * (r02 * an + r12 * ae + r22 * ad) - ktm * (s1 + s2 + s3 + s4)
    dvn2 = r00 * fx + r01 * fy + r02 * fz
    dve2 = r10 * fx + r11 * fy + r12 * fz
    dvd2 = r20 * fx + r21 * fy + r22 * fz + g
    d21, d34 = s2 - s1, s3 - s4
    dp2 = cp * (d21 + d34) - gx * q * r
    dq2 = cq * (d34 - d21) - gy * r * p
    dr2 = cr * ((s1 + s2) - (s3 + s4)) - gz * p * q
    dqw2 = -0.5 * (qx * p + qy * q + qz * r)
    dqx2 = 0.5 * (qw * p + qy * r - qz * q)
    dqy2 = 0.5 * (qw * q - qx * r + qz * p)
    dqz2 = 0.5 * (qw * r + qx * q - qy * p)
    vn2, ve2, vd2 = vn, ve, vd
    vn, ve, vd = vn0 + h2 * dvn2, ve0 + h2 * dve2, vd0 + h2 * dvd2
    qw = qw0 + h2 * dqw2
    qx = qx0 + h2 * dqx2
    qy = qy0 + h2 * dqy2
    qz = qz0 + h2 * dqz2
    p, q, r = p0 + h2 * dp2, q0 + h2 * dq2, r0 + h2 * dr2
    # Stage 3.
    o1 = o10 + a3 * e1
    o2 = o20 + a3 * e2
    o3 = o30 + a3 * e3
    o4 = o40 + a3 * e4
    s1 = o1 * o1
    s2 = o2 * o2
    s3 = o3 * o3
    s4 = o4 * o4
    x2, y2, z2 = qx + qx, qy + qy, qz + qz
    xx, yy, zz = qx * x2, qy * y2, qz * z2
    xy, xz, yz = qx * y2, qx * z2, qy * z2
    wx, wy, wz = qw * x2, qw * y2, qw * z2
    r00, r01, r02 = 1.0 - (yy + zz), xy - wz, xz + wy
    r10, r11, r12 = xy + wz, 1.0 - (xx + zz), yz - wx
    r20, r21, r22 = xz - wy, yz + wx, 1.0 - (xx + yy)
    an, ae, ad = vn - wn, ve - we, vd - wd
    k = nkd * (so0 + a3 * se)
    fx = (nd0 + k) * (r00 * an + r10 * ae + r20 * ad)
    fy = (nd1 + k) * (r01 * an + r11 * ae + r21 * ad)
    fz = nd2 * (r02 * an + r12 * ae + r22 * ad) - ktm * (s1 + s2 + s3 + s4)
    dvn3 = r00 * fx + r01 * fy + r02 * fz
    dve3 = r10 * fx + r11 * fy + r12 * fz
    dvd3 = r20 * fx + r21 * fy + r22 * fz + g
    d21, d34 = s2 - s1, s3 - s4
    dp3 = cp * (d21 + d34) - gx * q * r
    dq3 = cq * (d34 - d21) - gy * r * p
    dr3 = cr * ((s1 + s2) - (s3 + s4)) - gz * p * q
    dqw3 = -0.5 * (qx * p + qy * q + qz * r)
    dqx3 = 0.5 * (qw * p + qy * r - qz * q)
    dqy3 = 0.5 * (qw * q - qx * r + qz * p)
    dqz3 = 0.5 * (qw * r + qx * q - qy * p)
    vn3, ve3, vd3 = vn, ve, vd
    vn, ve, vd = vn0 + h * dvn3, ve0 + h * dve3, vd0 + h * dvd3
    qw = qw0 + h * dqw3
    qx = qx0 + h * dqx3
    qy = qy0 + h * dqy3
    qz = qz0 + h * dqz3
    p, q, r = p0 + h * dp3, q0 + h * dq3, r0 + h * dr3
    # Stage 4.
    o1 = o10 + a4 * e1
    o2 = o20 + a4 * e2
    o3 = o30 + a4 * e3
    o4 = o40 + a4 * e4
    s1 = o1 * o1
    s2 = o2 * o2
    s3 = o3 * o3
    s4 = o4 * o4
    x2, y2, z2 = qx + qx, qy + qy, qz + qz
    xx, yy, zz = qx * x2, qy * y2, qz * z2
    xy, xz, yz = qx * y2, qx * z2, qy * z2
    wx, wy, wz = qw * x2, qw * y2, qw * z2
    r00, r01, r02 = 1.0 - (yy + zz), xy - wz, xz + wy
    r10, r11, r12 = xy + wz, 1.0 - (xx + zz), yz - wx
    r20, r21, r22 = xz - wy, yz + wx, 1.0 - (xx + yy)
    an, ae, ad = vn - wn, ve - we, vd - wd
    k = nkd * (so0 + a4 * se)
    fx = (nd0 + k) * (r00 * an + r10 * ae + r20 * ad)
    fy = (nd1 + k) * (r01 * an + r11 * ae + r21 * ad)
    fz = nd2 * (r02 * an + r12 * ae + r22 * ad) - ktm * (s1 + s2 + s3 + s4)
    dvn4 = r00 * fx + r01 * fy + r02 * fz
    dve4 = r10 * fx + r11 * fy + r12 * fz
    dvd4 = r20 * fx + r21 * fy + r22 * fz + g
    d21, d34 = s2 - s1, s3 - s4
    dp4 = cp * (d21 + d34) - gx * q * r
    dq4 = cq * (d34 - d21) - gy * r * p
    dr4 = cr * ((s1 + s2) - (s3 + s4)) - gz * p * q
    dqw4 = -0.5 * (qx * p + qy * q + qz * r)
    dqx4 = 0.5 * (qw * p + qy * r - qz * q)
    dqy4 = 0.5 * (qw * q - qx * r + qz * p)
    dqz4 = 0.5 * (qw * r + qx * q - qy * p)

    qw = qw0 + h6 * (dqw1 + 2.0 * (dqw2 + dqw3) + dqw4)
    qx = qx0 + h6 * (dqx1 + 2.0 * (dqx2 + dqx3) + dqx4)
    qy = qy0 + h6 * (dqy1 + 2.0 * (dqy2 + dqy3) + dqy4)
    qz = qz0 + h6 * (dqz1 + 2.0 * (dqz2 + dqz3) + dqz4)
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw = qw / n
    qx = qx / n
    qy = qy / n
    qz = qz / n
    # Position: its stage derivatives are the stage velocities (stage 1: v0, stage 4: vn).
    pn = pn0 + h6 * (vn0 + 2.0 * (vn2 + vn3) + vn)
    pe = pe0 + h6 * (ve0 + 2.0 * (ve2 + ve3) + ve)
    pd = pd0 + h6 * (vd0 + 2.0 * (vd2 + vd3) + vd)
    o1 = o10 + af * e1
    o2 = o20 + af * e2
    o3 = o30 + af * e3
    o4 = o40 + af * e4
    if pd > 0.0:
        # Below the ground: put the vehicle back on it, at rest and level, keeping heading.
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return (
            pn,
            pe,
            0.0,
            0.0,
            0.0,
            0.0,
            math.cos(0.5 * yaw),
            0.0,
            0.0,
            math.sin(0.5 * yaw),
            0.0,
            0.0,
            0.0,
            o1,
            o2,
            o3,
            o4,
        )
    return (
        pn,
        pe,
        pd,
        vn0 + h6 * (dvn1 + 2.0 * (dvn2 + dvn3) + dvn4),
        ve0 + h6 * (dve1 + 2.0 * (dve2 + dve3) + dve4),
        vd0 + h6 * (dvd1 + 2.0 * (dvd2 + dvd3) + dvd4),
        qw,
        qx,
        qy,
        qz,
        p0 + h6 * (dp1 + 2.0 * (dp2 + dp3) + dp4),
        q0 + h6 * (dq1 + 2.0 * (dq2 + dq3) + dq4),
        r0 + h6 * (dr1 + 2.0 * (dr2 + dr3) + dr4),
        o1,
        o2,
        o3,
        o4,
    )


def step(
    state: RigidBodyState,
    rotor_commands_rad_s: Rotors4,
    wind_ned_m_s: Vec3,
    dt_s: float,
    params: QuadrotorParams,
) -> RigidBodyState:
    """One fixed RK4 step of :class:`RigidBodyState` (see :func:`step_flat`)."""
    x = step_flat(
        state.to_flat(), rotor_commands_rad_s, wind_ned_m_s, dt_s, model_constants(params)
    )
    return RigidBodyState.from_flat(x)


class BatchedDynamics:
    """RK4 of many vehicles sharing one :class:`QuadrotorParams`, vectorised over vehicles.

    The arithmetic is that of :func:`step_flat`, written on (N,) columns, so the two agree
    to rounding (the tests check 1e-12). Use it for co-hosted vehicles, where it costs a
    few µs per vehicle per step instead of ~15 µs.

    Parameters
    ----------
    params
        The shared vehicle model.
    """

    def __init__(self, params: QuadrotorParams) -> None:
        self._c = model_constants(params)

    @property
    def constants(self) -> ModelConstants:
        """The shared model constants."""
        return self._c

    def derivative(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Derivative of states ``x`` (N, 17) under commands ``u`` (N, 4) and wind ``w`` (N, 3)."""
        c = self._c
        vn, ve, vd = x[:, 3], x[:, 4], x[:, 5]
        qw, qx, qy, qz = x[:, 6], x[:, 7], x[:, 8], x[:, 9]
        p, q, r = x[:, 10], x[:, 11], x[:, 12]
        o1, o2, o3, o4 = x[:, 13], x[:, 14], x[:, 15], x[:, 16]
        kt = c.thrust_coeff
        t1 = kt * o1 * o1
        t2 = kt * o2 * o2
        t3 = kt * o3 * o3
        t4 = kt * o4 * o4
        thrust = t1 + t2 + t3 + t4
        rx, ry, sp = c.rotor_x_m, c.rotor_y_m, c.rotor_spin
        tau_x = -(ry[0] * t1 + ry[1] * t2 + ry[2] * t3 + ry[3] * t4)
        tau_y = rx[0] * t1 + rx[1] * t2 + rx[2] * t3 + rx[3] * t4
        tau_z = c.torque_coeff_m * (sp[0] * t1 + sp[1] * t2 + sp[2] * t3 + sp[3] * t4)
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qw * qz)
        r02 = 2.0 * (qx * qz + qw * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - qw * qx)
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        an = vn - w[:, 0]
        ae = ve - w[:, 1]
        ad = vd - w[:, 2]
        bu = r00 * an + r10 * ae + r20 * ad
        bv = r01 * an + r11 * ae + r21 * ad
        bw = r02 * an + r12 * ae + r22 * ad
        kd = c.rotor_drag * (o1 + o2 + o3 + o4)
        dg = c.drag_n_s_m
        fx = -(dg[0] + kd) * bu
        fy = -(dg[1] + kd) * bv
        fz = -dg[2] * bw - thrust
        inv_m = 1.0 / c.mass_kg
        ix, iy, iz = c.inertia_kg_m2
        it = c.inv_tau_s
        out = np.empty_like(x)
        out[:, 0] = vn
        out[:, 1] = ve
        out[:, 2] = vd
        out[:, 3] = (r00 * fx + r01 * fy + r02 * fz) * inv_m
        out[:, 4] = (r10 * fx + r11 * fy + r12 * fz) * inv_m
        out[:, 5] = (r20 * fx + r21 * fy + r22 * fz) * inv_m + GRAVITY_M_S2
        out[:, 6] = -0.5 * (qx * p + qy * q + qz * r)
        out[:, 7] = 0.5 * (qw * p + qy * r - qz * q)
        out[:, 8] = 0.5 * (qw * q - qx * r + qz * p)
        out[:, 9] = 0.5 * (qw * r + qx * q - qy * p)
        out[:, 10] = (tau_x - (q * iz * r - r * iy * q)) / ix
        out[:, 11] = (tau_y - (r * ix * p - p * iz * r)) / iy
        out[:, 12] = (tau_z - (p * iy * q - q * ix * p)) / iz
        out[:, 13:17] = (u - x[:, 13:17]) * it
        return out

    def step(
        self,
        x: NDArray[np.float64],
        omega_cmd: NDArray[np.float64],
        wind_ned: NDArray[np.float64],
        dt_s: float,
    ) -> NDArray[np.float64]:
        """RK4 step of all vehicles: ``x`` (N, 17), ``omega_cmd`` (N, 4), ``wind_ned`` (N, 3)."""
        u = np.clip(omega_cmd, 0.0, self._c.rotor_speed_max_rad_s)
        h = dt_s
        k1 = self.derivative(x, u, wind_ned)
        k2 = self.derivative(x + 0.5 * h * k1, u, wind_ned)
        k3 = self.derivative(x + 0.5 * h * k2, u, wind_ned)
        k4 = self.derivative(x + h * k3, u, wind_ned)
        out = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        qn = np.sqrt(np.sum(out[:, 6:10] * out[:, 6:10], axis=1))
        out[:, 6:10] /= qn[:, None]
        below = out[:, 2] > 0.0
        if np.any(below):
            qw, qx, qy, qz = out[below, 6], out[below, 7], out[below, 8], out[below, 9]
            yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            out[below, 6] = np.cos(0.5 * yaw)
            out[below, 7] = 0.0
            out[below, 8] = 0.0
            out[below, 9] = np.sin(0.5 * yaw)
            out[below, 2] = 0.0
            out[np.ix_(below, [3, 4, 5, 10, 11, 12])] = 0.0
        return out
