"""PX4's MAVLink conventions used by the simulated autopilot, without pymavlink.

* flight modes in PX4's ``custom_mode`` encoding (``px4_custom_mode.h``): the union
  ``{uint16 reserved; uint8 main_mode; uint8 sub_mode}``, i.e.
  ``custom_mode = main_mode << 16 | sub_mode << 24``, which is also what MAVSDK decodes;
* ``MAV_RESULT`` values returned by the direct API (the same number goes into COMMAND_ACK);
* ``MAV_LANDED_STATE`` and the HEARTBEAT ``base_mode`` flags PX4 reports per mode.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "FlightMode",
    "LandedState",
    "MainMode",
    "MavResult",
    "MavSeverity",
    "base_mode_flags",
    "custom_mode",
    "decode_custom_mode",
]


class MainMode(IntEnum):
    """``PX4_CUSTOM_MAIN_MODE``."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(IntEnum):
    """``PX4_CUSTOM_SUB_MODE_AUTO``."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's ``custom_mode`` word of a (main, sub) mode pair."""
    return (int(main_mode) & 0xFF) << 16 | (int(sub_mode) & 0xFF) << 24


def decode_custom_mode(value: int) -> tuple[int, int]:
    """``(main_mode, sub_mode)`` of a ``custom_mode`` word."""
    return (value >> 16) & 0xFF, (value >> 24) & 0xFF


class FlightMode(IntEnum):
    """The modes this autopilot implements, valued by their PX4 ``custom_mode`` word."""

    POSCTL = custom_mode(MainMode.POSCTL)
    """Position control; with no sticks it holds position (PX4 "Position")."""
    OFFBOARD = custom_mode(MainMode.OFFBOARD)
    """Follow SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET setpoints."""
    AUTO_TAKEOFF = custom_mode(MainMode.AUTO, AutoSubMode.TAKEOFF)
    """Climb to the takeoff altitude, then hold (AUTO_LOITER)."""
    AUTO_LOITER = custom_mode(MainMode.AUTO, AutoSubMode.LOITER)
    """Hold position (PX4 "Hold")."""
    AUTO_RTL = custom_mode(MainMode.AUTO, AutoSubMode.RTL)
    """Return to home and land."""
    AUTO_LAND = custom_mode(MainMode.AUTO, AutoSubMode.LAND)
    """Land at the current position."""

    @property
    def label(self) -> str:
        """PX4's display name (QGroundControl's)."""
        return _LABELS[self]

    @classmethod
    def from_main_sub(cls, main_mode: int, sub_mode: int) -> FlightMode | None:
        """The mode of a (main, sub) pair, ``None`` if it is not implemented here.

        As PX4 does, ``AUTO`` with sub-mode 0 means MISSION (not implemented) and the
        POSCTL sub-mode is ignored.
        """
        if main_mode == MainMode.POSCTL:
            return cls.POSCTL
        if main_mode == MainMode.OFFBOARD:
            return cls.OFFBOARD
        if main_mode == MainMode.AUTO:
            value = custom_mode(main_mode, sub_mode)
            for m in cls:
                if m.value == value:
                    return m
        return None


_LABELS = {
    FlightMode.POSCTL: "Position",
    FlightMode.OFFBOARD: "Offboard",
    FlightMode.AUTO_TAKEOFF: "Takeoff",
    FlightMode.AUTO_LOITER: "Hold",
    FlightMode.AUTO_RTL: "Return",
    FlightMode.AUTO_LAND: "Land",
}


class MavResult(IntEnum):
    """``MAV_RESULT`` (MAVLink common)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class LandedState(IntEnum):
    """``MAV_LANDED_STATE`` (MAVLink common), as EXTENDED_SYS_STATE reports it."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavSeverity(IntEnum):
    """``MAV_SEVERITY`` of STATUSTEXT (MAVLink common)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


_CUSTOM_MODE_ENABLED = 1
_AUTO_ENABLED = 4
_GUIDED_ENABLED = 8
_STABILIZE_ENABLED = 16
_MANUAL_INPUT_ENABLED = 64
_SAFETY_ARMED = 128


def base_mode_flags(mode: FlightMode, armed: bool) -> int:
    """HEARTBEAT ``base_mode`` as PX4's commander reports it for ``mode``."""
    flags = _CUSTOM_MODE_ENABLED
    if armed:
        flags |= _SAFETY_ARMED
    if mode == FlightMode.POSCTL:
        flags |= _MANUAL_INPUT_ENABLED | _STABILIZE_ENABLED | _GUIDED_ENABLED
    else:
        flags |= _AUTO_ENABLED | _STABILIZE_ENABLED | _GUIDED_ENABLED
    return flags
