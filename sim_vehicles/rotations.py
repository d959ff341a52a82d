"""Quaternions and rotations in plain Python floats (the hot path of the simulator).

Conventions (PX4's and MAVLink's):

* quaternions are ``(w, x, y, z)`` tuples, Hamilton product, and ``q`` rotates body FRD
  vectors into the world NED frame: ``v_ned = q ⊗ v_frd ⊗ q*``;
* Euler angles are the intrinsic Z-Y-X sequence (yaw, pitch, roll), as in ATTITUDE.

Everything here is a pure function of tuples of floats; numpy is not used because the
per-call overhead of small arrays dominates at this size.
"""

from __future__ import annotations

import math

__all__ = [
    "Quat",
    "Vec3",
    "cross",
    "dot",
    "norm",
    "quat_conj",
    "quat_from_euler",
    "quat_from_two_vectors",
    "quat_from_yaw",
    "quat_mul",
    "quat_normalize",
    "quat_to_dcm",
    "quat_to_euler",
    "rotate",
    "rotate_inverse",
    "wrap_pi",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def dot(a: Vec3, b: Vec3) -> float:
    """Scalar product."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    """Vector product ``a × b``."""
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def norm(a: Vec3) -> float:
    """Euclidean norm."""
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def quat_mul(p: Quat, q: Quat) -> Quat:
    """Hamilton product ``p ⊗ q``."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def quat_conj(q: Quat) -> Quat:
    """Conjugate (the inverse of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q: Quat) -> Quat:
    """``q / |q|``; the identity for a zero quaternion."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate ``v`` by the unit quaternion ``q`` (body to world: ``R(q) v``)."""
    w, x, y, z = q
    # t = 2 (q_vec × v); v' = v + w t + q_vec × t
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def rotate_inverse(q: Quat, v: Vec3) -> Vec3:
    """Rotate ``v`` by the inverse of ``q`` (world to body: ``R(q)ᵀ v``)."""
    return rotate((q[0], -q[1], -q[2], -q[3]), v)


def quat_to_dcm(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    """Rotation matrix ``R(q)`` as three rows."""
    w, x, y, z = q
    return (
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
    )


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Quaternion of the Z-Y-X Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_from_yaw(yaw_rad: float) -> Quat:
    """Level attitude with heading ``yaw_rad``."""
    return (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))


def quat_to_euler(q: Quat) -> Vec3:
    """Z-Y-X Euler angles ``(roll, pitch, yaw)`` of ``q``, rad (pitch clamped at ±π/2)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def quat_from_two_vectors(src: Vec3, dst: Vec3) -> Quat:
    """Shortest-arc rotation taking the direction of ``src`` onto that of ``dst``.

    Matches PX4's ``Quatf(src, dst)``: for opposite vectors a rotation of π about an axis
    orthogonal to ``src`` is returned.
    """
    c = cross(src, dst)
    d = dot(src, dst)
    n_src = norm(src)
    n_dst = norm(dst)
    nn = n_src * n_dst
    if nn == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    # Nearly opposite: (d + |a||b|, c) loses precision as eps/θ, the π fallback as θ;
    # switching at θ = 1e-8 bounds both errors by ~1e-8 rad.
    if d < 0.0 and norm(c) < 1e-8 * nn:
        # Opposite: rotate by π about the axis of src's smallest component.
        ax = abs(src[0])
        ay = abs(src[1])
        az = abs(src[2])
        if ax <= ay and ax <= az:
            axis = cross(src, (1.0, 0.0, 0.0))
        elif ay <= az:
            axis = cross(src, (0.0, 1.0, 0.0))
        else:
            axis = cross(src, (0.0, 0.0, 1.0))
        return quat_normalize((0.0, axis[0], axis[1], axis[2]))
    return quat_normalize((d + nn, c[0], c[1], c[2]))
