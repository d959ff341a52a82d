"""PX4's multicopter control laws, cascaded: position → velocity → thrust → attitude → rates.

These are ports of PX4's ``PositionControl`` (mc_pos_control), ``ControlMath``,
``AttitudeControl`` (mc_att_control), ``RateControl`` (mc_rate_control) and the
sequential-desaturation control allocator (airmode off), on plain floats. Conventions follow
PX4: NED, normalised thrust vectors (hover = ``MPC_THR_HOVER``, positive up is −z),
normalised torques in [−1, 1]. A setpoint component that is not controlled is ``nan``, as in
PX4's ``trajectory_setpoint``.

The controllers hold only their own integrators and filters; gains come in frozen
dataclasses built from the parameters (:mod:`sim_vehicles.parameters`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicles.dynamics import GRAVITY_M_S2
from sim_vehicles.rotations import Quat, Vec3, quat_from_two_vectors

__all__ = [
    "AttitudeGains",
    "MixerOutput",
    "PositionControlGains",
    "PositionController",
    "RateController",
    "RateGains",
    "attitude_rate_setpoint",
    "constrain_xy",
    "limit_tilt",
    "mix_quad_x",
    "mix_quad_x_flat",
    "thrust_to_attitude",
]

NAN = float("nan")
_SQRT1_2 = math.sqrt(0.5)


def _finite(v: float) -> bool:
    return v == v and v not in (math.inf, -math.inf)


def constrain_xy(
    v0: tuple[float, float], v1: tuple[float, float], vmax: float
) -> tuple[float, float]:
    """PX4 ``ControlMath::constrainXY``: ``v0 + v1`` limited to ``vmax``, ``v0`` first."""
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if math.hypot(sx, sy) <= vmax:
        return (sx, sy)
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= vmax:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax)
    if math.hypot(v1[0] - v0[0], v1[1] - v0[1]) < 0.001:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax)
    n1 = math.hypot(v1[0], v1[1])
    if n0 < 0.001:
        return (v1[0] / n1 * vmax, v1[1] / n1 * vmax)
    u1 = (v1[0] / n1, v1[1] / n1)
    m = u1[0] * v0[0] + u1[1] * v0[1]
    c = v0[0] * v0[0] + v0[1] * v0[1] - vmax * vmax
    s = -m + math.sqrt(m * m - c)
    return (v0[0] + u1[0] * s, v0[1] + u1[1] * s)


def limit_tilt(body_z: Vec3, max_angle_rad: float) -> Vec3:
    """PX4 ``ControlMath::limitTilt`` of a unit vector against world z = (0, 0, 1)."""
    d = body_z[2]
    angle = math.acos(max(-1.0, min(1.0, d)))
    if angle <= max_angle_rad:
        return body_z
    rx, ry, rz = body_z[0], body_z[1], body_z[2] - d
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    if n * n < 1.2e-7:
        rx, ry, rz, n = 1.0, 0.0, 0.0, 1.0
    s, c = math.sin(max_angle_rad), math.cos(max_angle_rad)
    return (s * rx / n, s * ry / n, c + s * rz / n)


def thrust_to_attitude(thr_sp: Vec3, yaw_sp_rad: float) -> tuple[Quat, float]:
    """PX4 ``ControlMath::thrustToAttitude``: attitude setpoint and collective thrust.

    The body z axis is aligned with ``-thr_sp`` and the heading is ``yaw_sp_rad``.
    """
    bz0, bz1, bz2 = -thr_sp[0], -thr_sp[1], -thr_sp[2]
    n = math.sqrt(bz0 * bz0 + bz1 * bz1 + bz2 * bz2)
    if n * n < 1.2e-7:
        bz0, bz1, bz2, n = 0.0, 0.0, 1.0, 1.0
    bz0, bz1, bz2 = bz0 / n, bz1 / n, bz2 / n
    yc0, yc1 = -math.sin(yaw_sp_rad), math.cos(yaw_sp_rad)
    # body_x = y_C × body_z (y_C has no z component)
    bx0 = yc1 * bz2
    bx1 = -yc0 * bz2
    bx2 = yc0 * bz1 - yc1 * bz0
    if bz2 < 0.0:
        bx0, bx1, bx2 = -bx0, -bx1, -bx2
    if abs(bz2) < 1e-6:
        bx0, bx1, bx2 = 0.0, 0.0, 1.0
    nx = math.sqrt(bx0 * bx0 + bx1 * bx1 + bx2 * bx2)
    bx0, bx1, bx2 = bx0 / nx, bx1 / nx, bx2 / nx
    by0 = bz1 * bx2 - bz2 * bx1
    by1 = bz2 * bx0 - bz0 * bx2
    by2 = bz0 * bx1 - bz1 * bx0
    # Quaternion of the rotation matrix with columns (bx, by, bz).
    m00, m01, m02 = bx0, by0, bz0
    m10, m11, m12 = bx1, by1, bz1
    m20, m21, m22 = bx2, by2, bz2
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q, n


@dataclass(frozen=True, slots=True)
class PositionControlGains:
    """Gains and limits of :class:`PositionController` (PX4 ``MPC_*``)."""

    pos_p: Vec3
    """MPC_XY_P, MPC_XY_P, MPC_Z_P, 1/s."""
    vel_p: Vec3
    """MPC_XY_VEL_P_ACC (×2), MPC_Z_VEL_P_ACC, 1/s."""
    vel_i: Vec3
    """MPC_XY_VEL_I_ACC (×2), MPC_Z_VEL_I_ACC, 1/s²."""
    vel_d: Vec3
    """MPC_XY_VEL_D_ACC (×2), MPC_Z_VEL_D_ACC, dimensionless."""
    hover_thrust: float
    """MPC_THR_HOVER, normalised."""
    thr_max: float
    """MPC_THR_MAX."""
    thr_xy_margin: float
    """MPC_THR_XY_MARG."""
    tilt_max_rad: float
    """MPC_TILTMAX_AIR, rad."""


class PositionController:
    """PX4 ``PositionControl``: position P, velocity PID with anti-windup, thrust vector.

    The integrator is the only state (``vel_int``, m/s²).
    """

    def __init__(self) -> None:
        self.vel_int: list[float] = [0.0, 0.0, 0.0]
        self.vel_sp: Vec3 = (0.0, 0.0, 0.0)
        self.acc_sp: Vec3 = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        """Zero the velocity integrator."""
        self.vel_int = [0.0, 0.0, 0.0]

    def update(
        self,
        pos: Vec3,
        vel: Vec3,
        vel_dot: Vec3 | list[float],
        pos_sp: Vec3,
        vel_ff: Vec3,
        acc_ff: Vec3,
        g: PositionControlGains,
        vel_max_xy: float,
        vel_max_up: float,
        vel_max_down: float,
        thr_min: float,
        dt: float,
    ) -> Vec3:
        """One control step; returns the thrust vector setpoint (NED, normalised).

        ``pos_sp``, ``vel_ff``, ``acc_ff`` components may be ``nan`` (not controlled); each
        axis must have at least one finite component (checked by the caller). Components are
        finite or nan (``x != x`` is the nan test); the three axes are written out.
        """
        kx, _, kz = g.pos_p
        # --- position control: P with feed-forward velocity.
        sx, sy, sz = pos_sp
        vx, vy, vz = vel_ff
        ex = ey = ez = 0.0
        if sx == sx:
            ex = (sx - pos[0]) * kx
            vx = vx + ex if vx == vx else ex
        if sy == sy:
            ey = (sy - pos[1]) * kx
            vy = vy + ey if vy == vy else ey
        if sz == sz:
            ez = (sz - pos[2]) * kz
            vz = vz + ez if vz == vz else ez
        if vx == vx and vy == vy:
            fx, fy = vx - ex, vy - ey
            sx, sy = ex + fx, ey + fy
            if math.hypot(sx, sy) <= vel_max_xy:  # constrain_xy's unconstrained case, inline
                vx, vy = sx, sy
            else:
                vx, vy = constrain_xy((ex, ey), (fx, fy), vel_max_xy)
        if vz == vz:
            vz = -vel_max_up if vz < -vel_max_up else (vel_max_down if vz > vel_max_down else vz)
        self.vel_sp = (vx, vy, vz)

        # --- velocity control: PID, added to the acceleration feed-forward.
        vi = self.vel_int
        i2 = vi[2]
        vi[2] = -GRAVITY_M_S2 if i2 < -GRAVITY_M_S2 else (GRAVITY_M_S2 if i2 > GRAVITY_M_S2 else i2)
        pxy, _, pz = g.vel_p
        dxy, _, dz = g.vel_d
        ax, ay, az = acc_ff
        ux = uy = uz = NAN  # velocity errors
        if vx == vx:
            ux = vx - vel[0]
            a = ux * pxy + vi[0] - vel_dot[0] * dxy
            ax = ax + a if ax == ax else a
        if vy == vy:
            uy = vy - vel[1]
            a = uy * pxy + vi[1] - vel_dot[1] * dxy
            ay = ay + a if ay == ay else a
        if vz == vz:
            uz = vz - vel[2]
            a = uz * pz + vi[2] - vel_dot[2] * dz
            az = az + a if az == az else a
        if ax != ax:
            ax = 0.0
        if ay != ay:
            ay = 0.0
        if az != az:
            az = 0.0
        self.acc_sp = (ax, ay, az)

        # --- acceleration to thrust (PX4 _accelerationControl).
        ht = g.hover_thrust
        b0, b1, b2 = -ax, -ay, GRAVITY_M_S2 - az
        n = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        bz = (0.0, 0.0, 1.0) if n < 1e-9 else (b0 / n, b1 / n, b2 / n)
        bz0, bz1, bz2 = limit_tilt(bz, g.tilt_max_rad)
        thrust_ned_z = az * (ht / GRAVITY_M_S2) - ht
        collective = -thr_min
        if bz2 > 0:
            c = thrust_ned_z / bz2
            if not collective < c:  # min(c, -thr_min)
                collective = c
        t0, t1, t2 = bz0 * collective, bz1 * collective, bz2 * collective

        # --- anti-windup and thrust saturation (PX4 _velocityControl).
        thr_max = g.thr_max
        if uz == uz and ((t2 >= -thr_min and uz >= 0.0) or (t2 <= -thr_max and uz <= 0.0)):
            uz = 0.0
        txy = math.hypot(t0, t1)
        tmax2 = thr_max * thr_max
        margin = g.thr_xy_margin
        alloc_h = margin if margin < txy else txy  # min(txy, margin)
        rest = tmax2 - alloc_h * alloc_h
        t2_min = -math.sqrt(0.0 if rest < 0.0 else rest)
        if t2_min > t2:  # max(t2, t2_min)
            t2 = t2_min
        txy_max2 = tmax2 - t2 * t2
        txy_max = math.sqrt(txy_max2) if txy_max2 > 0.0 else 0.0
        if txy > txy_max:
            t0 = t0 / txy * txy_max
            t1 = t1 / txy * txy_max
        # Tracking anti-windup in the horizontal plane.
        k = GRAVITY_M_S2 / ht
        prod0, prod1 = t0 * k, t1 * k
        if ax * ax + ay * ay > prod0 * prod0 + prod1 * prod1:
            lim0, lim1 = prod0, prod1
        else:
            lim0, lim1 = ax, ay
        arw = 2.0 / pxy
        ixy, _, iz = g.vel_i
        if ux == ux:
            vi[0] += (ux - arw * (ax - lim0)) * ixy * dt
        if uy == uy:
            vi[1] += (uy - arw * (ay - lim1)) * ixy * dt
        if uz == uz:
            vi[2] += uz * iz * dt
        return (t0, t1, t2)


@dataclass(frozen=True, slots=True)
class AttitudeGains:
    """Gains of :func:`attitude_rate_setpoint` (PX4 ``MC_*_P``, ``MC_YAW_WEIGHT``)."""

    p: Vec3
    """MC_ROLL_P, MC_PITCH_P, MC_YAW_P / MC_YAW_WEIGHT, 1/s."""
    yaw_weight: float
    """MC_YAW_WEIGHT."""
    rate_max: Vec3
    """MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX, rad/s."""


def attitude_rate_setpoint(q: Quat, q_sp: Quat, yawspeed_ff: float, g: AttitudeGains) -> Vec3:
    """PX4 ``AttitudeControl::update``: body-rate setpoint from attitude error.

    Roll and pitch (the thrust direction) take priority over yaw, weighted by
    ``MC_YAW_WEIGHT``; ``yawspeed_ff`` (world z, rad/s) is added unless ``nan``. The
    quaternion algebra is inlined (this runs at the physics rate).
    """
    w, x, y, z = q
    dw, dx, dy, dz = q_sp
    # Body z axes (third column of R) of the current and desired attitudes.
    e0, e1, e2 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
    d0, d1, d2 = (
        2.0 * (dx * dz + dw * dy),
        2.0 * (dy * dz - dw * dx),
        1.0 - 2.0 * (dx * dx + dy * dy),
    )
    # Shortest rotation from e to d (unit vectors): (1 + e·d, e × d), normalised.
    rw = 1.0 + e0 * d0 + e1 * d1 + e2 * d2
    rx = e1 * d2 - e2 * d1
    ry = e2 * d0 - e0 * d2
    rz = e0 * d1 - e1 * d0
    n = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    if n < 1e-6:
        rw, rx, ry, rz = quat_from_two_vectors((e0, e1, e2), (d0, d1, d2))
    else:
        rw = rw / n
        rx = rx / n
        ry = ry / n
        rz = rz / n
    if abs(rx) > 1.0 - 1e-5 or abs(ry) > 1.0 - 1e-5:
        aw = dw
        ax = dx
        ay = dy
        az = dz
    else:
        # qd_red = r ⊗ q
        aw = rw * w - rx * x - ry * y - rz * z
        ax = rw * x + rx * w + ry * z - rz * y
        ay = rw * y - rx * z + ry * w + rz * x
        az = rw * z + rx * y - ry * x + rz * w
    # q_mix = qd_red* ⊗ q_sp (only its w and z are needed)
    mw = aw * dw + ax * dx + ay * dy + az * dz
    mz = aw * dz - ax * dy + ay * dx - az * dw
    if mw < 0.0:
        mw, mz = -mw, -mz
    mw = mw if mw < 1.0 else 1.0  # max(-1, min(1, ·)), as the builtins pick
    mw = mw if mw > -1.0 else -1.0
    mz = mz if mz < 1.0 else 1.0
    mz = mz if mz > -1.0 else -1.0
    yw = g.yaw_weight
    cw, cz = math.cos(yw * math.acos(mw)), math.sin(yw * math.asin(mz))
    # qd = qd_red ⊗ (cw, 0, 0, cz)
    qw_ = aw * cw - az * cz
    qx_ = ax * cw + ay * cz
    qy_ = ay * cw - ax * cz
    qz_ = aw * cz + az * cw
    # qe = q* ⊗ qd (vector part), canonical sign
    ew = w * qw_ + x * qx_ + y * qy_ + z * qz_
    ex = w * qx_ - x * qw_ - y * qz_ + z * qy_
    ey = w * qy_ + x * qz_ - y * qw_ - z * qx_
    ez = w * qz_ - x * qy_ + y * qx_ - z * qw_
    sgn = 2.0 if ew >= 0.0 else -2.0
    p0, p1, p2 = g.p
    r0 = sgn * ex * p0
    r1 = sgn * ey * p1
    r2 = sgn * ez * p2
    if yawspeed_ff == yawspeed_ff:
        # World z expressed in body axes: third row of R.
        r0 += 2.0 * (x * z - w * y) * yawspeed_ff
        r1 += 2.0 * (y * z + w * x) * yawspeed_ff
        r2 += (1.0 - 2.0 * (x * x + y * y)) * yawspeed_ff
    l0, l1, l2 = g.rate_max
    return (
        l0 if r0 > l0 else (-l0 if r0 < -l0 else r0),
        l1 if r1 > l1 else (-l1 if r1 < -l1 else r1),
        l2 if r2 > l2 else (-l2 if r2 < -l2 else r2),
    )


@dataclass(frozen=True, slots=True)
class RateGains:
    """Gains of :class:`RateController` (PX4 ``MC_*RATE_{P,I,D,K}``, ``MC_*_INT_LIM``)."""

    p: Vec3
    """K·P per axis."""
    i: Vec3
    """K·I per axis."""
    d: Vec3
    """K·D per axis."""
    int_lim: Vec3
    """Integrator limits, normalised torque."""


class RateController:
    """PX4 ``RateControl``: PID on body rates with saturation-aware integration."""

    def __init__(self) -> None:
        self.rate_int: list[float] = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        """Zero the integrators."""
        self.rate_int = [0.0, 0.0, 0.0]

    def update(
        self,
        rates: Vec3,
        rates_sp: Vec3,
        ang_accel: Vec3 | list[float],
        g: RateGains,
        dt: float,
        landed: bool,
        sat_pos: tuple[bool, bool, bool],
        sat_neg: tuple[bool, bool, bool],
    ) -> Vec3:
        """Normalised torque setpoint; integrators frozen while landed."""
        ri = self.rate_int
        gp, gi, gd = g.p, g.i, g.d
        e0 = rates_sp[0] - rates[0]
        e1 = rates_sp[1] - rates[1]
        e2 = rates_sp[2] - rates[2]
        out = (
            gp[0] * e0 + ri[0] - gd[0] * ang_accel[0],
            gp[1] * e1 + ri[1] - gd[1] * ang_accel[1],
            gp[2] * e2 + ri[2] - gd[2] * ang_accel[2],
        )
        if not landed:
            # Per axis: skip when saturated in the error's direction; PX4 reduces
            # integration for large errors (i_factor); keep within the limit (unrolled).
            lim = g.int_lim
            if not ((sat_pos[0] and e0 > 0.0) or (sat_neg[0] and e0 < 0.0)):
                f = e0 * _INV_400_DEG
                f = 1.0 - f * f
                if f > 0.0:
                    v = ri[0] + f * gi[0] * e0 * dt
                    if -lim[0] < v < lim[0]:
                        ri[0] = v
            if not ((sat_pos[1] and e1 > 0.0) or (sat_neg[1] and e1 < 0.0)):
                f = e1 * _INV_400_DEG
                f = 1.0 - f * f
                if f > 0.0:
                    v = ri[1] + f * gi[1] * e1 * dt
                    if -lim[1] < v < lim[1]:
                        ri[1] = v
            if not ((sat_pos[2] and e2 > 0.0) or (sat_neg[2] and e2 < 0.0)):
                f = e2 * _INV_400_DEG
                f = 1.0 - f * f
                if f > 0.0:
                    v = ri[2] + f * gi[2] * e2 * dt
                    if -lim[2] < v < lim[2]:
                        ri[2] = v
        return out


_INV_400_DEG = 1.0 / math.radians(400.0)


@dataclass(frozen=True, slots=True)
class MixerOutput:
    """Per-rotor thrust fractions and the saturation flags of the torque axes."""

    thrust_fractions: tuple[float, float, float, float]
    """Each rotor's thrust as a fraction of its maximum, in [0, 1]."""
    saturated_pos: tuple[bool, bool, bool]
    """Roll, pitch, yaw torque could not be increased."""
    saturated_neg: tuple[bool, bool, bool]
    """Roll, pitch, yaw torque could not be decreased."""


# Quad-X normalised effectiveness columns (PX4 rotor order): roll, pitch, yaw.
_ROLL = (-_SQRT1_2, _SQRT1_2, _SQRT1_2, -_SQRT1_2)
_PITCH = (_SQRT1_2, -_SQRT1_2, _SQRT1_2, -_SQRT1_2)
_YAW = (1.0, 1.0, -1.0, -1.0)
_THRUST = (1.0, 1.0, 1.0, 1.0)


def _desat_gain(u: list[float], d: tuple[float, ...], lo: float, hi: float) -> float:
    k_min = 0.0
    k_max = 0.0
    for ui, di in zip(u, d, strict=True):
        if abs(di) < 1.2e-7:
            continue
        if ui < lo:
            k = (lo - ui) / di
            k_min = min(k_min, k)
            k_max = max(k_max, k)
        if ui > hi:
            k = (hi - ui) / di
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    return k_min + k_max


def _desaturate(
    u: list[float], d: tuple[float, ...], lo: float, hi: float, reduce_only: bool = False
) -> float:
    """PX4 ``desaturateActuators`` (two passes); returns the total gain applied."""
    total = 0.0
    for scale in (1.0, 0.5):
        k = scale * _desat_gain(u, d, lo, hi)
        if reduce_only and k > 0.0:
            return total
        for i in range(4):
            u[i] += k * d[i]
        total += k
    return total


_NO_SAT = (False, False, False)


def mix_quad_x(collective: float, torque: Vec3) -> MixerOutput:
    """PX4's sequential desaturation (airmode off) for a quad-X, normalised.

    Roll and pitch are mixed with thrust; thrust is only reduced to unsaturate, then roll
    and pitch are reduced; yaw is added last and reduced to fit (with 15 % headroom at the
    top), and thrust reduced once more if needed. Unsaturated commands take a fast path.
    """
    f0, f1, f2, f3, sat_pos, sat_neg = mix_quad_x_flat(collective, torque)
    return MixerOutput((f0, f1, f2, f3), sat_pos, sat_neg)


def mix_quad_x_flat(
    collective: float, torque: Vec3
) -> tuple[float, float, float, float, tuple[bool, bool, bool], tuple[bool, bool, bool]]:
    """:func:`mix_quad_x` as a flat tuple ``(f0, f1, f2, f3, saturated_pos, saturated_neg)``
    (the autopilot's rate loop: no :class:`MixerOutput` per call)."""
    tr, tp, ty = torque
    a = _SQRT1_2 * (tp - tr)
    b = _SQRT1_2 * (tr + tp)
    u0 = collective + a + ty
    u1 = collective - a + ty
    u2 = collective + b - ty
    u3 = collective - b - ty
    if (
        0.0 <= u0 <= 1.0
        and 0.0 <= u1 <= 1.0
        and 0.0 <= u2 <= 1.0
        and 0.0 <= u3 <= 1.0
        and 0.0 <= u0 - ty <= 1.0
        and 0.0 <= u1 - ty <= 1.0
        and 0.0 <= u2 + ty <= 1.0
        and 0.0 <= u3 + ty <= 1.0
    ):
        return (u0, u1, u2, u3, _NO_SAT, _NO_SAT)
    u = [collective * _THRUST[i] + tr * _ROLL[i] + tp * _PITCH[i] for i in range(4)]
    _desaturate(u, _THRUST, 0.0, 1.0, reduce_only=True)
    kr = _desaturate(u, _ROLL, 0.0, 1.0)
    kp = _desaturate(u, _PITCH, 0.0, 1.0)
    for i in range(4):
        u[i] += ty * _YAW[i]
    ky = _desaturate(u, _YAW, 0.0, 1.15)
    _desaturate(u, _THRUST, 0.0, 1.0, reduce_only=True)
    # Adding k times an axis' column changes that torque by k: the torque left unallocated
    # is -k, and a positive remainder means the axis is saturated upwards.
    eps = 1e-6
    return (
        min(max(u[0], 0.0), 1.0),
        min(max(u[1], 0.0), 1.0),
        min(max(u[2], 0.0), 1.0),
        min(max(u[3], 0.0), 1.0),
        (kr < -eps, kp < -eps, ky < -eps),
        (kr > eps, kp > eps, ky > eps),
    )
