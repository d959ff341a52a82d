"""Offboard setpoints: the contract between a path-following controller and an autopilot.

These are the contents of MAVLink's SET_POSITION_TARGET_LOCAL_NED (``MAV_FRAME_LOCAL_NED``)
and SET_ATTITUDE_TARGET, with units in the names and ``None`` for a component the autopilot
must ignore (its ``type_mask`` bits). The agent produces them, the MAVLink link encodes them,
the simulated autopilot decodes MAVLink back into them, and the lockstep harness passes them
straight from controller to autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "AttitudeMask",
    "AttitudeTarget",
    "PositionMask",
    "PositionTarget",
]

Vec3 = tuple[float, float, float]


class PositionMask:
    """POSITION_TARGET_TYPEMASK bits (MAVLink common)."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048
    POSITION = X_IGNORE | Y_IGNORE | Z_IGNORE
    VELOCITY = VX_IGNORE | VY_IGNORE | VZ_IGNORE
    ACCELERATION = AX_IGNORE | AY_IGNORE | AZ_IGNORE


class AttitudeMask:
    """ATTITUDE_TARGET_TYPEMASK bits (MAVLink common)."""

    BODY_ROLL_RATE_IGNORE = 1
    BODY_PITCH_RATE_IGNORE = 2
    BODY_YAW_RATE_IGNORE = 4
    THRUST_BODY_SET = 32
    THROTTLE_IGNORE = 64
    ATTITUDE_IGNORE = 128
    RATES = BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE | BODY_YAW_RATE_IGNORE


def _finite(v: Vec3 | None) -> bool:
    return v is None or all(math.isfinite(x) for x in v)


@dataclass(frozen=True)
class PositionTarget:
    """A SET_POSITION_TARGET_LOCAL_NED setpoint in the vehicle's own LOCAL_NED frame."""

    position_ned_m: Vec3 | None = None
    """Position (north, east, down), m; ``None`` = ignored."""
    velocity_ned_m_s: Vec3 | None = None
    """Velocity, m/s; ``None`` = ignored (or feed-forward absent)."""
    accel_ned_m_s2: Vec3 | None = None
    """Acceleration feed-forward, m/s²; ``None`` = ignored."""
    yaw_rad: float | None = None
    """Yaw angle from north, rad; ``None`` = ignored."""
    yaw_rate_rad_s: float | None = None
    """Yaw rate, rad/s; ``None`` = ignored."""

    @property
    def type_mask(self) -> int:
        """The MAVLink ``type_mask`` of this setpoint."""
        m = 0
        if self.position_ned_m is None:
            m |= PositionMask.POSITION
        if self.velocity_ned_m_s is None:
            m |= PositionMask.VELOCITY
        if self.accel_ned_m_s2 is None:
            m |= PositionMask.ACCELERATION
        if self.yaw_rad is None:
            m |= PositionMask.YAW_IGNORE
        if self.yaw_rate_rad_s is None:
            m |= PositionMask.YAW_RATE_IGNORE
        return m

    @property
    def is_finite(self) -> bool:
        """Whether every given component is finite (NaN/inf setpoints are refused)."""
        scalars = (self.yaw_rad, self.yaw_rate_rad_s)
        return (
            _finite(self.position_ned_m)
            and _finite(self.velocity_ned_m_s)
            and _finite(self.accel_ned_m_s2)
            and all(s is None or math.isfinite(s) for s in scalars)
        )

    @classmethod
    def from_fields(
        cls,
        type_mask: int,
        pos: Vec3,
        vel: Vec3,
        acc: Vec3,
        yaw: float,
        yaw_rate: float,
    ) -> PositionTarget:
        """Decode MAVLink fields; a partly ignored vector group counts as ignored."""
        return cls(
            position_ned_m=None if type_mask & PositionMask.POSITION else tuple(pos),
            velocity_ned_m_s=None if type_mask & PositionMask.VELOCITY else tuple(vel),
            accel_ned_m_s2=None if type_mask & PositionMask.ACCELERATION else tuple(acc),
            yaw_rad=None if type_mask & PositionMask.YAW_IGNORE else float(yaw),
            yaw_rate_rad_s=None if type_mask & PositionMask.YAW_RATE_IGNORE else float(yaw_rate),
        )


@dataclass(frozen=True)
class AttitudeTarget:
    """A SET_ATTITUDE_TARGET setpoint: attitude and/or body rates, with collective thrust."""

    thrust: float
    """Normalised collective thrust in [0, 1] (PX4 semantics; hover is MPC_THR_HOVER)."""
    q_wxyz: tuple[float, float, float, float] | None = None
    """Attitude quaternion (w, x, y, z), body FRD to local NED; ``None`` = ignored."""
    body_rates_rad_s: Vec3 | None = None
    """Body rates (roll, pitch, yaw) FRD, rad/s; ``None`` = ignored."""

    @property
    def type_mask(self) -> int:
        """The MAVLink ``type_mask`` of this setpoint."""
        m = 0
        if self.q_wxyz is None:
            m |= AttitudeMask.ATTITUDE_IGNORE
        if self.body_rates_rad_s is None:
            m |= AttitudeMask.RATES
        return m

    @property
    def is_finite(self) -> bool:
        """Whether every given component is finite and thrust is in [0, 1]."""
        q_ok = self.q_wxyz is None or all(math.isfinite(x) for x in self.q_wxyz)
        return (
            math.isfinite(self.thrust)
            and 0.0 <= self.thrust <= 1.0
            and q_ok
            and _finite(self.body_rates_rad_s)
        )
