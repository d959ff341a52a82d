"""A :class:`~tcpf_gcs.agent.link.VehicleLink` over MAVLink 2/UDP to one autopilot.

This is the one module of :mod:`tcpf_gcs` that imports pymavlink. ``MAVLINK20=1`` is put in
the environment before the import (without it ``mavutil`` speaks MAVLink 1 and
signing is a silent no-op); frames are built and decoded with the v2 ``common`` dialect's
codec objects (``MAVLink.decode`` and ``msg.pack``), never with ``mavutil`` connections, so
that the link owns its socket and its timing.

Transport (:class:`LinkUrl`)
    ``udpin://HOST:PORT`` binds ``HOST:PORT`` and replies to the address the vehicle's frames
    come from (what MAVSDK's ``udpin://0.0.0.0:14540`` does; for PX4 SITL instance ``i`` the
    port is ``14540 + i``, :func:`offboard_url`). ``udpout://HOST:PORT`` sends to a known
    remote from an ephemeral port (real vehicles, serial bridges; the vehicle learns the
    link from its HEARTBEAT). pymavlink's spellings ``udpin:HOST:PORT``/``udpout:HOST:PORT``
    and ``udp://`` (= ``udpin``) are accepted too; an empty host means 127.0.0.1.

Identity
    The link is a companion computer of the vehicle: system id = the vehicle's id, component
    ``MAV_COMP_ID_ONBOARD_COMPUTER`` (191), HEARTBEAT type ``MAV_TYPE_ONBOARD_CONTROLLER``
    at 1 Hz: a component of the vehicle's system, as MAVLink's id assignment rules have it
    (mavlink.io/en/services/mavlink_id_assignment.html) and as MAVROS does by default
    (configurable, e.g. a GCS-like id).

Protocol
    The vehicle is the autopilot component (1) of system ``vehicle_id``; its HEARTBEAT gives
    the flavour (PX4 or ArduPilot), mode and arming state. At connect (and again after a
    link loss or a reboot, seen as ``time_boot_ms`` going backwards) the link sets
    LOCAL_POSITION_NED and ATTITUDE_QUATERNION to ``telemetry_rate_hz`` with
    MAV_CMD_SET_MESSAGE_INTERVAL, requests GPS_GLOBAL_ORIGIN and HOME_POSITION with
    MAV_CMD_REQUEST_MESSAGE until they arrive, and reads the hover thrust parameter
    (MPC_THR_HOVER / MOT_THST_HOVER). Commands are COMMAND_LONGs resent with an incremented
    ``confirmation`` until their COMMAND_ACK; one command per command id is in flight.

Robustness
    Input is parsed per datagram; garbage, truncated frames, bad CRCs, unknown message ids,
    frames of other systems, unsigned or badly signed frames (when a key is set) are dropped
    and counted in :class:`MavlinkCounters`. Nothing the network sends raises out of
    :meth:`MavlinkLink.poll`.

Signing
    With a 32-byte key every outgoing frame is signed (``link_id``, timestamp in 10 µs units
    since 2015-01-01 from the injected clock, never decreasing) and every incoming frame
    must carry a valid signature with a fresh timestamp per (link, system, component).

Recording and bridging
    With ``tlog_path`` every accepted frame received and every frame sent is written, each
    prefixed by its 8-byte big-endian UNIX time in µs (the ``.tlog`` format of MAVProxy and
    QGroundControl; ``mavutil.mavlink_connection(path)`` reads it). :meth:`MavlinkLink.on_frame`
    hands every accepted frame of the vehicle to a callback, :meth:`MavlinkLink.inject` sends
    a ground station's frames unchanged.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # must precede any pymavlink import

import contextlib
import errno
import hashlib
import logging
import math
import queue
import socket
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO, Any

from pymavlink.dialects.v20 import common as mavlink

from tcpf_core.clock import Clock, SystemClock
from tcpf_core.frames import FrameMap, Geodetic
from tcpf_core.ports import PortInUseError, VehiclePorts
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_core.signing_keys import load_signing_key, parse_signing_key
from tcpf_gcs.agent.link import (
    CommandResult,
    CommandTicket,
    Flavour,
    VehicleCommand,
    VehicleLink,
    VehicleState,
)

if mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pragma: no cover - guards the import above
    raise ImportError("pymavlink's v20 dialect is not MAVLink 2; check the installation")

__all__ = [
    "ARDUPILOT_COPTER_MODES",
    "LinkUrl",
    "MavCommand",
    "MavlinkCounters",
    "MavlinkLink",
    "MavlinkSettings",
    "decode_ardupilot_mode",
    "decode_px4_mode",
    "encode_command",
    "load_signing_key",
    "offboard_message_names",
    "offboard_url",
    "parse_signing_key",
    "px4_custom_mode",
]

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
Address = tuple[str, int]
Params7 = tuple[float, float, float, float, float, float, float]

_NAN = math.nan
_CLOCK_DRIFT = 200e-6
"""Largest rate at which the vehicle clock may run slower than the link clock (200 ppm)."""
_CLOCK_STEP_S = 0.1
"""Samples lagging the tracked vehicle clock by more than this may mean it stepped back."""
_CLOCK_STEP_AFTER_S = 1.0
"""... once every sample has lagged so for this long while the vehicle clock kept pace."""
_CLOCK_STEP_PACE = 0.99
"""Kept pace: the vehicle clock advanced at least this fraction of the link clock's time."""
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z
_NEW_STREAM_TOLERANCE = 6_000_000  # 60 s in 10 µs units (pymavlink's and the spec's choice)
_MAX_DATAGRAMS_PER_POLL = 512
_MAX_INJECT_BYTES = 65_507
_STATUSTEXT_KEPT = 20

_OWN_MESSAGES = frozenset(
    {
        "HEARTBEAT",
        "COMMAND_LONG",
        "PARAM_REQUEST_READ",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_ATTITUDE_TARGET",
    }
)


# --------------------------------------------------------------------------- pure helpers


def offboard_message_names() -> frozenset[str]:
    """The MAVLink messages this link sends of its own (injected frames excluded)."""
    return _OWN_MESSAGES


_PX4_MAIN = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
    10: "TERMINATION",
}
_PX4_AUTO_SUB = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
    10: "VTOL_TAKEOFF",
}
_PX4_POSCTL_SUB = {0: "", 1: "ORBIT", 2: "SLOW"}
_PX4_MAIN_OFFBOARD = 6


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's ``custom_mode`` word: ``main_mode << 16 | sub_mode << 24`` (``px4_custom_mode.h``)."""
    return (int(main_mode) & 0xFF) << 16 | (int(sub_mode) & 0xFF) << 24


def decode_px4_mode(custom_mode: int) -> str:
    """PX4 mode name of a HEARTBEAT ``custom_mode`` (``OFFBOARD``, ``AUTO.LOITER``, ...).

    Names follow MAVSDK/MAVROS (``POSCTL``, ``AUTO.TAKEOFF``); an unknown pair decodes as
    ``PX4(main,sub)``.
    """
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = _PX4_MAIN.get(main)
    if name is None:
        return f"PX4({main},{sub})"
    if main == 4:
        sub_name = _PX4_AUTO_SUB.get(sub)
        return f"AUTO.{sub_name}" if sub_name else f"PX4({main},{sub})"
    if main == 3:
        sub_name = _PX4_POSCTL_SUB.get(sub)
        if sub_name is None:
            return f"PX4({main},{sub})"
        return f"POSCTL.{sub_name}" if sub_name else "POSCTL"
    return name


ARDUPILOT_COPTER_MODES: dict[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}
"""ArduCopter ``custom_mode`` numbers (``ArduCopter/mode.h``, ``Mode::Number``)."""

_AP = {name: number for number, name in ARDUPILOT_COPTER_MODES.items()}
_AP_OFFBOARD_MODES = frozenset({_AP["GUIDED"], _AP["GUIDED_NOGPS"]})


def decode_ardupilot_mode(custom_mode: int) -> str:
    """ArduCopter mode name of a HEARTBEAT ``custom_mode`` (``ARDUPILOT(n)`` if unknown)."""
    return ARDUPILOT_COPTER_MODES.get(int(custom_mode), f"ARDUPILOT({int(custom_mode)})")


def _mode_name(flavour: Flavour, custom_mode: int) -> str:
    if flavour is Flavour.ARDUPILOT:
        return decode_ardupilot_mode(custom_mode)
    return decode_px4_mode(custom_mode)


def _in_offboard(flavour: Flavour, custom_mode: int) -> bool:
    if flavour is Flavour.ARDUPILOT:
        return custom_mode in _AP_OFFBOARD_MODES
    return (custom_mode >> 16) & 0xFF == _PX4_MAIN_OFFBOARD


@dataclass(frozen=True)
class MavCommand:
    """One COMMAND_LONG: the command id, its seven parameters and a label for messages."""

    command: int
    """MAV_CMD id."""
    params: Params7
    """param1 .. param7."""
    label: str
    """What it does, for messages (``"set mode GUIDED"``)."""


def _set_mode_px4(main: int, sub: int, label: str) -> MavCommand:
    flag = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    return MavCommand(
        mavlink.MAV_CMD_DO_SET_MODE, (flag, float(main), float(sub), 0.0, 0.0, 0.0, 0.0), label
    )


def _set_mode_ardupilot(mode_name: str) -> MavCommand:
    flag = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    return MavCommand(
        mavlink.MAV_CMD_DO_SET_MODE,
        (flag, float(_AP[mode_name]), 0.0, 0.0, 0.0, 0.0, 0.0),
        f"set mode {mode_name}",
    )


def _arm(arm: bool) -> MavCommand:
    return MavCommand(
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        (1.0 if arm else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        "arm" if arm else "disarm",
    )


def encode_command(
    flavour: Flavour,
    command: VehicleCommand,
    argument: float = _NAN,
    *,
    home_alt_m: float | None = None,
    custom_mode: int | None = None,
) -> tuple[MavCommand, ...]:
    """The COMMAND_LONGs, in order, that carry out ``command`` on a ``flavour`` autopilot.

    Each must be accepted before the next is sent.

    Parameters
    ----------
    flavour
        The autopilot family.
    command, argument
        What the agent asks; TAKEOFF's argument is the altitude above home, m (``nan``:
        the autopilot's default, PX4 only).
    home_alt_m
        Home altitude AMSL, m (PX4's NAV_TAKEOFF takes an AMSL altitude in param7).
    custom_mode
        The autopilot's current ``custom_mode`` (ArduPilot: TAKEOFF skips the switch to
        GUIDED when already in it).

    Raises
    ------
    ValueError
        If the command cannot be encoded (an infinite or non-positive altitude, an altitude
        without a known home, an ArduPilot takeoff without altitude).

    Notes
    -----
    PX4 (MAVSDK's choices): ARM/DISARM = MAV_CMD_COMPONENT_ARM_DISARM; TAKEOFF =
    MAV_CMD_NAV_TAKEOFF with param7 = home AMSL + argument (``nan`` = MIS_TAKEOFF_ALT) and
    yaw/latitude/longitude ``nan`` (keep current); OFFBOARD and HOLD = MAV_CMD_DO_SET_MODE
    with PX4 custom modes OFFBOARD (6) and AUTO.LOITER (4, 3); LAND = MAV_CMD_NAV_LAND here;
    RTL = MAV_CMD_NAV_RETURN_TO_LAUNCH.

    ArduPilot (Copter): OFFBOARD = GUIDED; TAKEOFF = GUIDED (unless already), then
    MAV_CMD_NAV_TAKEOFF with param7 = the argument (altitude above home); HOLD = BRAKE (the
    link follows with LOITER once stopped, see :class:`MavlinkSettings`); LAND and RTL =
    modes LAND and RTL; arming as PX4.
    """
    if command is VehicleCommand.ARM:
        return (_arm(True),)
    if command is VehicleCommand.DISARM:
        return (_arm(False),)
    if command is VehicleCommand.TAKEOFF:
        if not math.isnan(argument) and not (math.isfinite(argument) and argument > 0.0):
            raise ValueError(
                f"takeoff altitude must be a positive number of metres, got {argument}"
            )
        if flavour is Flavour.ARDUPILOT:
            if math.isnan(argument):
                raise ValueError("ArduPilot takeoff needs an altitude above home (no default)")
            steps: list[MavCommand] = []
            if custom_mode is None or custom_mode not in _AP_OFFBOARD_MODES:
                steps.append(_set_mode_ardupilot("GUIDED"))
            steps.append(
                MavCommand(
                    mavlink.MAV_CMD_NAV_TAKEOFF,
                    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(argument)),
                    "takeoff",
                )
            )
            return tuple(steps)
        if math.isnan(argument):
            alt = _NAN
        elif home_alt_m is None or not math.isfinite(home_alt_m):
            raise ValueError("takeoff to an altitude needs the home position (not yet known)")
        else:
            alt = home_alt_m + argument
        return (
            MavCommand(
                mavlink.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, _NAN, _NAN, _NAN, alt), "takeoff"
            ),
        )
    if flavour is Flavour.ARDUPILOT:
        mode = {
            VehicleCommand.OFFBOARD: "GUIDED",
            VehicleCommand.HOLD: "BRAKE",
            VehicleCommand.LAND: "LAND",
            VehicleCommand.RTL: "RTL",
        }[command]
        return (_set_mode_ardupilot(mode),)
    if command is VehicleCommand.OFFBOARD:
        return (_set_mode_px4(_PX4_MAIN_OFFBOARD, 0, "set mode OFFBOARD"),)
    if command is VehicleCommand.HOLD:
        return (_set_mode_px4(4, 3, "set mode AUTO.LOITER"),)
    if command is VehicleCommand.LAND:
        return (
            MavCommand(mavlink.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, _NAN, _NAN, _NAN, _NAN), "land"),
        )
    if command is VehicleCommand.RTL:
        return (MavCommand(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (0.0,) * 7, "return to launch"),)
    raise ValueError(f"unknown command {command!r}")  # pragma: no cover


# --------------------------------------------------------------------------- addresses, keys


_LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class LinkUrl:
    """Where the link's UDP socket listens or sends.

    ``mode`` ``"udpin"``: bind ``host:port`` (port 0: any free port) and reply to whoever
    the vehicle's frames come from. ``"udpout"``: send to ``host:port``.
    """

    mode: str
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> LinkUrl:
        """Parse ``udpin://H:P``, ``udpout://H:P``, ``udp://H:P`` or ``udpin:H:P`` forms."""
        text = url.strip()
        scheme, sep, rest = text.partition("://")
        if not sep:
            scheme, sep, rest = text.partition(":")
        scheme = scheme.lower()
        modes = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout"}
        if not sep or scheme not in modes:
            raise ValueError(
                f"MAVLink link URL {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT"
            )
        host, colon, port_text = rest.rpartition(":")
        if not colon:
            raise ValueError(f"MAVLink link URL {url!r}: missing :PORT")
        try:
            port = int(port_text)
        except ValueError:
            raise ValueError(
                f"MAVLink link URL {url!r}: port {port_text!r} is not a number"
            ) from None
        mode = modes[scheme]
        lo = 0 if mode == "udpin" else 1
        if not lo <= port <= 65535:
            raise ValueError(f"MAVLink link URL {url!r}: port must be in {lo}..65535")
        host = host.strip("[]") or _LOOPBACK
        return cls(mode, host, port)

    def __str__(self) -> str:
        return f"{self.mode}://{self.host}:{self.port}"


def offboard_url(ports: VehiclePorts, host: str = _LOOPBACK) -> str:
    """The ``udpin`` URL of a vehicle's offboard/API link (where it sends: ``14540 + i``)."""
    return f"udpin://{host}:{ports.offboard_remote}"


def _signing_timestamp(wall_ns: int) -> int:
    """MAVLink signing time: 10 µs units since 2015-01-01 00:00 UTC."""
    return max(0, (wall_ns - _SIGNING_EPOCH_UNIX_S * 1_000_000_000) // 10_000)


# --------------------------------------------------------------------------- settings, counters


@dataclass(frozen=True)
class MavlinkSettings:
    """How a :class:`MavlinkLink` behaves (every default follows PX4/MAVSDK practice)."""

    system_id: int | None = None
    """The link's own system id (``None``: the vehicle's id, as a companion computer)."""
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    """The link's own component id (191, MAV_COMP_ID_ONBOARD_COMPUTER)."""
    heartbeat_type: int = mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    """MAV_TYPE of the link's HEARTBEAT (a GCS-like link would use MAV_TYPE_GCS)."""
    autopilot_component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    """Component id of the vehicle's autopilot (1)."""
    bind_host: str | None = None
    """Local address of a ``udpout`` socket (``None``: 127.0.0.1 for a loopback remote,
    else 0.0.0.0). ``udpin`` binds the URL's host."""
    command_attempts: int = 3
    """Transmissions of a command before it times out (the first and the retries)."""
    command_timeout_s: float = 0.4
    """Wait for a COMMAND_ACK before each retransmission, s."""
    in_progress_timeout_s: float = 10.0
    """Wait for the final ACK after a MAV_RESULT_IN_PROGRESS, s (renewed by each one)."""
    telemetry_rate_hz: float = 50.0
    """Rate requested for LOCAL_POSITION_NED and ATTITUDE_QUATERNION."""
    other_stream_rates_hz: tuple[tuple[str, float], ...] = (
        ("ATTITUDE", 5.0),
        ("GLOBAL_POSITION_INT", 5.0),
        ("HIGHRES_IMU", 2.0),
        ("GPS_RAW_INT", 1.0),
        ("VFR_HUD", 2.0),
        ("POSITION_TARGET_LOCAL_NED", 2.0),
        ("ATTITUDE_TARGET", 2.0),
    )
    """Rates requested for streams the agent does not use (PX4's "onboard" link sends them
    at up to 100 Hz; decoding them would cost the agent more CPU than everything else it
    does). The GCS link of the vehicle is not affected; a rate of 0 disables the stream."""
    request_period_s: float = 1.5
    """Period of repeated requests (origin, home, hover parameter) until answered, s."""
    heartbeat_period_s: float = 1.0
    """Period of the link's own HEARTBEAT, s."""
    link_timeout_s: float = 1.0
    """Silence after which the vehicle counts as lost: the next frame starts a reconnect."""
    reboot_backstep_s: float = 2.0
    """A ``time_boot_ms`` this far behind the latest seen means the vehicle rebooted, s."""
    reboot_clock_lag_s: float = 0.5
    """A ``time_boot_ms`` behind the latest seen and this far behind the vehicle clock as the
    link tracks it (its least-delay offset from LOCAL_POSITION_NED) also means a reboot, s:
    this catches a restart after less than ``reboot_backstep_s`` of uptime (whose positions
    would otherwise all read as stale)."""
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing key (:func:`parse_signing_key`, :func:`load_signing_key`)."""
    signing_link_id: int = 0
    """Link id in the signatures of this link's frames."""
    tlog_path: str | Path | None = None
    """Where to record the link's frames (``.tlog`` format), ``None`` for no recording."""
    ardupilot_hold_loiter: bool = True
    """ArduPilot HOLD: switch BRAKE to LOITER once the vehicle has stopped."""

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(self.signing_key)}")
        if self.command_attempts < 1:
            raise ValueError(f"command_attempts must be >= 1, got {self.command_attempts}")
        positive = (
            "command_timeout_s",
            "in_progress_timeout_s",
            "telemetry_rate_hz",
            "request_period_s",
            "heartbeat_period_s",
            "link_timeout_s",
            "reboot_backstep_s",
            "reboot_clock_lag_s",
        )
        for name, hz in self.other_stream_rates_hz:
            if not hasattr(mavlink, f"MAVLINK_MSG_ID_{name}"):
                raise ValueError(f"other_stream_rates_hz: unknown MAVLink message {name!r}")
            if not (math.isfinite(hz) and hz >= 0):
                raise ValueError(f"other_stream_rates_hz: rate of {name} must be >= 0, got {hz}")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
        for name in ("component_id", "autopilot_component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be in 1..255, got {getattr(self, name)}")
        if self.system_id is not None and not 1 <= self.system_id <= 255:
            raise ValueError(f"system_id must be in 1..255, got {self.system_id}")
        if not 0 <= self.signing_link_id <= 255:
            raise ValueError(f"signing_link_id must be in 0..255, got {self.signing_link_id}")


@dataclass(frozen=True)
class MavlinkCounters:
    """What a link received, sent and dropped (each dropped frame or byte run once)."""

    rx_datagrams: int = 0
    """UDP datagrams received."""
    rx_bytes: int = 0
    """Bytes received."""
    rx_frames: int = 0
    """Frames accepted from the vehicle."""
    malformed: int = 0
    """Byte runs that were no frame (garbage, bad header, undecodable payload)."""
    truncated: int = 0
    """Frames cut short by the end of their datagram."""
    bad_crc: int = 0
    """Frames with a wrong checksum."""
    unknown_message: int = 0
    """Frames with a message id outside the common dialect."""
    foreign_system: int = 0
    """Valid frames of another system (or echoes of this link's own component)."""
    other_address: int = 0
    """Valid vehicle frames from another address while the vehicle's address was live
    (accepted as telemetry; replies keep going to the live address)."""
    unsigned_rejected: int = 0
    """Unsigned frames refused because signing is on."""
    bad_signature: int = 0
    """Signed frames refused: wrong key, replayed or stale timestamp."""
    invalid_telemetry: int = 0
    """Vehicle messages with impossible contents (NaN position, zero quaternion, latitude
    beyond ±90°, ...), ignored."""
    handler_errors: int = 0
    """Accepted frames whose handling raised (a bug: logged, counted, survived)."""
    rx_errors: int = 0
    """recvfrom() failures."""
    tx_frames: int = 0
    """Frames this link built and sent."""
    tx_bytes: int = 0
    """Bytes sent (own and injected frames)."""
    tx_errors: int = 0
    """Frames that could not be packed or sent."""
    tx_no_remote: int = 0
    """Frames not sent because the vehicle's address is not known yet."""
    injected_frames: int = 0
    """Ground-station datagrams sent unchanged (:meth:`MavlinkLink.inject`)."""
    injected_bytes: int = 0
    """Bytes of those datagrams."""
    injected_refused: int = 0
    """Injected datagrams refused (empty or too long)."""
    commands_sent: int = 0
    """Commands sent (first transmissions)."""
    command_retries: int = 0
    """Retransmissions of commands."""
    command_timeouts: int = 0
    """Commands that got no final COMMAND_ACK."""
    acks_unmatched: int = 0
    """COMMAND_ACKs for this link that matched no command in flight."""
    setpoints_sent: int = 0
    """Setpoints sent."""
    setpoints_refused: int = 0
    """Setpoints refused before sending (NaN/inf, thrust outside [0, 1])."""
    ignored_heartbeats: int = 0
    """Autopilot-component HEARTBEATs of an autopilot type that is not PX4 or ArduPilot."""
    reconnects: int = 0
    """Times telemetry resumed after ``link_timeout_s`` of silence."""
    reboots: int = 0
    """Vehicle reboots detected (``time_boot_ms`` went backwards)."""
    clock_steps: int = 0
    """Steps back of the vehicle clock against ours followed (a simulator that lost real time:
    every position would otherwise read as stale from then on)."""
    callback_errors: int = 0
    """Exceptions raised by :meth:`MavlinkLink.on_frame` callbacks (logged, survived)."""
    tlog_errors: int = 0
    """Failed writes to the tlog (recording stops after the first)."""

    @property
    def dropped(self) -> int:
        """Every frame or byte run dropped on input."""
        return (
            self.malformed
            + self.truncated
            + self.bad_crc
            + self.unknown_message
            + self.foreign_system
            + self.unsigned_rejected
            + self.bad_signature
            + self.invalid_telemetry
        )

    def as_dict(self) -> dict[str, int]:
        """Field name → value."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class _Counts:
    __slots__ = tuple(f.name for f in fields(MavlinkCounters))

    def __init__(self) -> None:
        for n in self.__slots__:
            setattr(self, n, 0)

    def freeze(self) -> MavlinkCounters:
        return MavlinkCounters(**{n: getattr(self, n) for n in self.__slots__})


# --------------------------------------------------------------------------- commands in flight


_RESULT_NAMES = {
    value: entry.name.removeprefix("MAV_RESULT_")
    for value, entry in mavlink.enums["MAV_RESULT"].items()
    if not entry.name.endswith("ENUM_END")
}


def _result_name(result: int) -> str:
    return _RESULT_NAMES.get(result, f"MAV_RESULT {result}")


class _Pending:
    """A command (one ticket, or an internal request) being carried out step by step."""

    __slots__ = (
        "attempts",
        "deadline_s",
        "in_progress",
        "index",
        "name",
        "on_done",
        "steps",
        "ticket",
    )

    def __init__(
        self,
        name: str,
        steps: tuple[MavCommand, ...],
        ticket: CommandTicket | None,
        on_done: Callable[[CommandResult, float], None] | None = None,
    ) -> None:
        self.name = name
        self.steps = steps
        self.ticket = ticket
        self.on_done = on_done
        self.index = 0
        self.attempts = 0
        self.deadline_s = math.inf
        self.in_progress = False

    @property
    def step(self) -> MavCommand:
        return self.steps[self.index]


# --------------------------------------------------------------------------- the link


# ---------------------------------------------------------------------------------------------
# The two messages that arrive every other tick, decoded without pymavlink's generic decoder
# (a third of an agent's tick on the fleet clock): the same checks (CRC with the message's
# CRC_EXTRA, MAVLink 2's trailing-zero truncation), fields by name as pymavlink gives them.


class _FastMessage:
    """A decoded message with the attributes pymavlink's message objects have for handlers."""

    __slots__ = ("_src",)
    MSG_ID = -1
    NAME = ""
    FIELDS: tuple[str, ...] = ()

    def __init__(self, src: tuple[int, int], values: tuple[Any, ...]) -> None:
        self._src = src
        for name, value in zip(self.FIELDS, values, strict=True):
            object.__setattr__(self, name, value)

    def get_msgId(self) -> int:
        return self.MSG_ID

    def get_type(self) -> str:
        return self.NAME

    def get_srcSystem(self) -> int:
        return self._src[0]

    def get_srcComponent(self) -> int:
        return self._src[1]


class _LocalPositionNed(_FastMessage):
    __slots__ = ("time_boot_ms", "vx", "vy", "vz", "x", "y", "z")
    MSG_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    NAME = "LOCAL_POSITION_NED"
    FIELDS = ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz")


class _AttitudeQuaternion(_FastMessage):
    __slots__ = ("pitchspeed", "q1", "q2", "q3", "q4", "rollspeed", "time_boot_ms", "yawspeed")
    MSG_ID = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    NAME = "ATTITUDE_QUATERNION"
    FIELDS = ("time_boot_ms", "q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed")


_FAST: dict[int, tuple[bytes, struct.Struct, type[_FastMessage]]] = {
    cls.MSG_ID: (bytes([pm.crc_extra]), struct.Struct(fmt), cls)
    for cls, pm, fmt in (
        (_LocalPositionNed, mavlink.MAVLink_local_position_ned_message, "<Iffffff"),
        (_AttitudeQuaternion, mavlink.MAVLink_attitude_quaternion_message, "<Ifffffff"),
    )
}
_BAD_CRC: Any = object()
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)


def _crc(data: bytes) -> int:
    if _mcrf4xx is not None:
        return int(_mcrf4xx(data, 0xFFFF))
    return int(mavlink.x25crc(data).crc)


def _fast_decode(frame: bytes) -> _FastMessage | None:
    """``frame`` decoded if it is a MAVLink 2 frame of one of :data:`_FAST` (``_BAD_CRC`` if
    its checksum is wrong); None: not one of them, for pymavlink's decoder."""
    if frame[0] != 0xFD:
        return None
    spec = _FAST.get(frame[7] | frame[8] << 8 | frame[9] << 16)
    if spec is None:
        return None
    extra, unpacker, cls = spec
    n = frame[1]
    end = 10 + n
    if _crc(frame[1:end] + extra) != frame[end] | frame[end + 1] << 8:
        return _BAD_CRC  # type: ignore[no-any-return]
    payload = frame[10:end]
    if n < unpacker.size:  # MAVLink 2 drops trailing zero bytes
        payload += bytes(unpacker.size - n)
    return cls((frame[5], frame[6]), unpacker.unpack_from(payload))


class MavlinkLink(VehicleLink):
    """MAVLink 2 over UDP to autopilot component 1 of system ``vehicle_id``.

    Parameters
    ----------
    url
        ``udpin://HOST:PORT`` or ``udpout://HOST:PORT`` (:class:`LinkUrl`).
    vehicle_id
        The vehicle's MAVLink system id; frames of other systems are dropped.
    clock
        Wall clock for tlog and signing timestamps, and the link clock's origin; the
        ``now_s`` given to :meth:`poll` and :meth:`send_setpoint` must be its
        ``monotonic()`` (default :class:`~tcpf_core.clock.SystemClock`).
    settings
        Everything else (:class:`MavlinkSettings`).

    Raises
    ------
    PortInUseError
        If a ``udpin`` port is already bound.
    ValueError
        For a bad URL, vehicle id or settings.
    OSError
        If the socket or the tlog cannot be opened.

    Notes
    -----
    Single-threaded except :meth:`submit` and :meth:`inject`, which any thread may call;
    everything happens in :meth:`poll`, which never blocks (call it at ≥ 100 Hz, or when
    :meth:`fileno` is readable). Until the vehicle's first HEARTBEAT the flavour is
    :attr:`Flavour.PX4` and :attr:`identified` is false; commands submitted then fail at once.
    """

    def __init__(
        self,
        url: str,
        vehicle_id: int,
        *,
        clock: Clock | None = None,
        settings: MavlinkSettings | None = None,
    ) -> None:
        if not 1 <= vehicle_id <= 255:
            raise ValueError(f"vehicle_id must be in 1..255, got {vehicle_id}")
        super().__init__(vehicle_id, Flavour.PX4)
        self.url = LinkUrl.parse(url)
        self.settings = s = settings if settings is not None else MavlinkSettings()
        self._clock: Clock = clock if clock is not None else SystemClock()
        self._t0_s = self._clock.monotonic()
        self._sysid = s.system_id if s.system_id is not None else vehicle_id
        self._compid = s.component_id
        self._ap_comp = s.autopilot_component_id
        self._c = _Counts()
        self._closed = False

        # codec: the encoder signs; the decoder never checks (signatures are checked here)
        self._mav = mavlink.MAVLink(None, self._sysid, self._compid)
        self._decoder = mavlink.MAVLink(None, 0, 0)
        self._key = s.signing_key
        if self._key is not None:
            sg = self._mav.signing
            sg.secret_key = self._key
            sg.link_id = s.signing_link_id
            sg.sign_outgoing = True
            sg.timestamp = _signing_timestamp(self._clock.wall_ns())
        self._stream_ts: dict[tuple[int, int, int], int] = {}

        self._remote: Address | None = None
        if self.url.mode == "udpout":
            self._remote = (socket.gethostbyname(self.url.host), self.url.port)
        self._sock = self._open_socket()
        self._local_port: int = self._sock.getsockname()[1]
        self._datagrams_sent: dict[int, int] = {}
        self._tlog: IO[bytes] | None = None
        try:
            if s.tlog_path is not None:
                self._tlog = open(s.tlog_path, "wb")  # noqa: SIM115 - closed in close()
        except BaseException:
            self._sock.close()
            raise
        self._next_tlog_flush_s = -math.inf

        self._callbacks: list[Callable[[bytes], None]] = []
        self._inject_q: queue.SimpleQueue[bytes] = queue.SimpleQueue()

        # vehicle state
        self.identified = False
        """Whether the vehicle's autopilot HEARTBEAT has been seen (flavour known)."""
        self._autopilot_type: int | None = None
        self._base_mode = 0
        self._custom_mode = 0
        self._position: Vec3 | None = None
        self._position_time_s = _NAN
        self._boot_offset_s = math.inf  # min over samples of (receive time − time_boot)
        self._boot_offset_at_s = -math.inf  # link time of the estimate
        # Samples lagging the estimate by > _CLOCK_STEP_S since (link time, time_boot, least
        # offset among them); None while samples are on time.
        self._lagging: tuple[float, float, float] | None = None
        self._velocity: Vec3 = (0.0, 0.0, 0.0)
        self._q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self._have_quaternion = False
        self._landed_state = 0
        self._battery_pct = _NAN
        self._origin: Geodetic | None = None
        self._home: Geodetic | None = None
        self._hover: float | None = None
        self._last_rx_s: float | None = None
        self._boot_ms_max: int | None = None
        self._state: VehicleState | None = None
        self._dirty = False
        self._status_texts: deque[tuple[float, int, str]] = deque(maxlen=_STATUSTEXT_KEPT)

        # protocol state
        self._queues: dict[int, deque[_Pending]] = {}
        self._wanted_msgs: dict[int, float] = {}  # message id -> next request time
        self._requesting: set[int] = set()
        self._wanted_intervals: dict[int, float] = {}
        self._setting_interval: set[int] = set()
        self._param_wanted: float | None = None  # next PARAM_REQUEST_READ time
        self._next_heartbeat_s = -math.inf
        self._hold_followup_s: float | None = None
        self._interval_us: dict[int, float] = {
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1e6 / s.telemetry_rate_hz,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1e6 / s.telemetry_rate_hz,
        }
        for name, hz in s.other_stream_rates_hz:
            mid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            self._interval_us[mid] = 1e6 / hz if hz > 0 else -1.0

        self._handlers: dict[int, Callable[[Any, float], None]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._on_local_position,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._on_attitude_quaternion,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._on_attitude,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._on_extended_sys_state,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._on_sys_status,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._on_battery_status,
            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._on_gps_global_origin,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._on_home_position,
            mavlink.MAVLINK_MSG_ID_COMMAND_ACK: self._on_command_ack,
            mavlink.MAVLINK_MSG_ID_PARAM_VALUE: self._on_param_value,
            mavlink.MAVLINK_MSG_ID_STATUSTEXT: self._on_statustext,
        }

    # ------------------------------------------------------------------ setup

    def _open_socket(self) -> socket.socket:
        u = self.url
        if u.mode == "udpin":
            host, port = u.host, u.port
        else:
            assert self._remote is not None
            host = self.settings.bind_host
            if host is None:
                host = _LOOPBACK if self._remote[0].startswith("127.") else "0.0.0.0"
            port = 0
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(port, f"vehicle {self.vehicle_id} MAVLink link") from exc
            raise
        return sock

    # ------------------------------------------------------------------ public

    @property
    def counters(self) -> MavlinkCounters:
        """A snapshot of the counters."""
        return self._c.freeze()

    @property
    def local_address(self) -> Address:
        """The (host, port) the link's socket is bound to."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def remote_address(self) -> Address | None:
        """Where frames go (``udpin``: learnt from the vehicle's frames; ``None`` until then)."""
        return self._remote

    @property
    def system_id(self) -> int:
        """The link's own system id."""
        return self._sysid

    @property
    def component_id(self) -> int:
        """The link's own component id."""
        return self._compid

    @property
    def vehicle_time_boot_s(self) -> float | None:
        """The vehicle's latest ``time_boot_ms`` (its own clock), s; ``None`` before any."""
        return None if self._boot_ms_max is None else self._boot_ms_max / 1000.0

    @property
    def autopilot_type(self) -> int | None:
        """HEARTBEAT.autopilot of the vehicle (MAV_AUTOPILOT), ``None`` before it."""
        return self._autopilot_type

    def fileno(self) -> int:
        """The socket's descriptor, for ``select`` over several links."""
        return self._sock.fileno()

    def status_texts(self) -> list[tuple[float, int, str]]:
        """The latest STATUSTEXTs of the vehicle: (received_s, MAV_SEVERITY, text)."""
        return list(self._status_texts)

    def frame_map(self, scenario_origin: Geodetic) -> FrameMap | None:
        """Scenario ENU ↔ this vehicle's LOCAL_NED, once its GPS_GLOBAL_ORIGIN is known."""
        if self._origin is None:
            return None
        return FrameMap(scenario_origin, self._origin)

    def on_frame(self, callback: Callable[[bytes], None]) -> Callable[[], None]:
        """Call ``callback(frame)`` with every frame accepted from the vehicle, as received.

        Called from :meth:`poll`; exceptions are logged and counted. Returns a function
        that unregisters the callback.
        """
        self._callbacks.append(callback)

        def remove() -> None:
            if callback in self._callbacks:
                self._callbacks.remove(callback)

        return remove

    def inject(self, frames: bytes) -> None:
        """Queue a ground station's datagram (framed, signed by it) for the vehicle, unchanged.

        Thread-safe; sent by the next :meth:`poll`. Counted apart from the link's own frames.
        """
        self._inject_q.put(bytes(frames))

    def state(self) -> VehicleState | None:
        if self._dirty:
            self._rebuild_state()
        return self._state

    def hover_thrust(self) -> float | None:
        return self._hover

    def send_setpoint(self, setpoint: PositionTarget | AttitudeTarget, now_s: float) -> None:
        if self._closed:
            return
        if not setpoint.is_finite:
            self._c.setpoints_refused += 1
            return
        ms = self._boot_ms(now_s)
        if isinstance(setpoint, PositionTarget):
            p = setpoint.position_ned_m or (0.0, 0.0, 0.0)
            v = setpoint.velocity_ned_m_s or (0.0, 0.0, 0.0)
            a = setpoint.accel_ned_m_s2 or (0.0, 0.0, 0.0)
            yaw = setpoint.yaw_rad if setpoint.yaw_rad is not None else 0.0
            rate = setpoint.yaw_rate_rad_s if setpoint.yaw_rate_rad_s is not None else 0.0
            msg: Any = mavlink.MAVLink_set_position_target_local_ned_message(
                ms,
                self.vehicle_id,
                self._ap_comp,
                mavlink.MAV_FRAME_LOCAL_NED,
                setpoint.type_mask,
                *p,
                *v,
                *a,
                yaw,
                rate,
            )
        elif isinstance(setpoint, AttitudeTarget):
            q = setpoint.q_wxyz or (1.0, 0.0, 0.0, 0.0)
            w = setpoint.body_rates_rad_s or (0.0, 0.0, 0.0)
            msg = mavlink.MAVLink_set_attitude_target_message(
                ms,
                self.vehicle_id,
                self._ap_comp,
                setpoint.type_mask,
                list(q),
                w[0],
                w[1],
                w[2],
                setpoint.thrust,
            )
        else:
            raise TypeError(f"not a setpoint: {setpoint!r}")
        if self._send(msg):
            self._c.setpoints_sent += 1

    def poll(self, now_s: float) -> None:
        if self._closed:
            return
        self._update_signing_time()
        for ticket in self._take_submitted():
            self._start_ticket(ticket, now_s)
        self._send_injected()
        self._receive(now_s)
        self._service_wants(now_s)
        self._service_commands(now_s)
        self._service_hold_followup(now_s)
        if now_s >= self._next_heartbeat_s and self._remote is not None:
            self._next_heartbeat_s = now_s + self.settings.heartbeat_period_s
            self._send(
                mavlink.MAVLink_heartbeat_message(
                    self.settings.heartbeat_type,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
        if self._tlog is not None and now_s >= self._next_tlog_flush_s:
            self._next_tlog_flush_s = now_s + 1.0
            try:
                self._tlog.flush()
            except OSError as exc:
                self._tlog_failed(exc)

    def close(self) -> None:
        """Close the socket and the tlog; pending tickets complete as failed."""
        if self._closed:
            return
        self._closed = True
        for q in self._queues.values():
            for p in q:
                closed = CommandResult(False, None, self._msg(p.name, "link closed"))
                self._finish(p, closed, self._clock.monotonic())
        self._queues.clear()
        for ticket in self._take_submitted():
            ticket.complete(
                CommandResult(False, None, self._msg(ticket.command.value, "link closed"))
            )
        self._sock.close()
        if self._tlog is not None:
            try:
                self._tlog.close()
            except OSError as exc:
                self._tlog_failed(exc)
            self._tlog = None

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ output

    def _boot_ms(self, now_s: float) -> int:
        return int(max(0.0, now_s - self._t0_s) * 1000.0) & 0xFFFFFFFF

    def _update_signing_time(self) -> None:
        if self._key is not None:
            sg = self._mav.signing
            sg.timestamp = max(sg.timestamp, _signing_timestamp(self._clock.wall_ns()))

    def _send(self, msg: Any) -> bool:
        """Frame ``msg`` (sequence number, signature) and send it to the vehicle."""
        if self._remote is None:
            self._c.tx_no_remote += 1
            return False
        try:
            buf = msg.pack(self._mav)
        except Exception:  # a value out of its field's range
            self._c.tx_errors += 1
            log.exception("vehicle %d: cannot pack %s", self.vehicle_id, msg.get_type())
            return False
        self._mav.seq = (self._mav.seq + 1) % 256
        if not self._sendto(buf):
            return False
        self._c.tx_frames += 1
        return True

    def _sendto(self, buf: bytes) -> bool:
        assert self._remote is not None
        try:
            self._sock.sendto(buf, self._remote)
        except OSError as exc:
            self._c.tx_errors += 1
            log.debug("vehicle %d: sendto %s: %s", self.vehicle_id, self._remote, exc)
            return False
        self._c.tx_bytes += len(buf)
        port = self._remote[1]
        self._datagrams_sent[port] = self._datagrams_sent.get(port, 0) + 1
        self._record(buf)
        return True

    def datagram_counts(self) -> tuple[dict[int, int], dict[int, int]]:
        """Datagrams received per local UDP port and sent per remote port, so far (the
        fleet clock's delivery ledger)."""
        return {self._local_port: self._c.rx_datagrams}, dict(self._datagrams_sent)

    def _send_injected(self) -> None:
        c = self._c
        while True:
            try:
                data = self._inject_q.get_nowait()
            except queue.Empty:
                return
            if not 0 < len(data) <= _MAX_INJECT_BYTES:
                c.injected_refused += 1
                continue
            if self._remote is None:
                c.tx_no_remote += 1
                continue
            if self._sendto(data):
                c.injected_frames += 1
                c.injected_bytes += len(data)

    def _record(self, buf: bytes) -> None:
        if self._tlog is None:
            return
        try:
            self._tlog.write(struct.pack(">Q", self._clock.wall_ns() // 1000) + buf)
        except OSError as exc:
            self._tlog_failed(exc)

    def _tlog_failed(self, exc: OSError) -> None:
        self._c.tlog_errors += 1
        log.error(
            "vehicle %d: tlog %s: %s; recording stops",
            self.vehicle_id,
            self.settings.tlog_path,
            exc,
        )
        tlog, self._tlog = self._tlog, None
        if tlog is not None:
            with contextlib.suppress(OSError):
                tlog.close()

    # ------------------------------------------------------------------ input

    def _receive(self, now_s: float) -> None:
        c = self._c
        for _ in range(_MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ECONNREFUSED after an ICMP error
                c.rx_errors += 1
                log.debug("vehicle %d: recvfrom: %s", self.vehicle_id, exc)
                return
            c.rx_datagrams += 1
            c.rx_bytes += len(data)
            try:
                self._handle_datagram(data, addr, now_s)
            except Exception:  # a parsing bug: survive, count, log
                c.handler_errors += 1
                log.exception("vehicle %d: error parsing a datagram from %s", self.vehicle_id, addr)

    @staticmethod
    def _next_magic(data: bytes, start: int) -> int:
        j1 = data.find(b"\xfd", start)
        j2 = data.find(b"\xfe", start)
        js = [j for j in (j1, j2) if j >= 0]
        return min(js) if js else -1

    def _handle_datagram(self, data: bytes, addr: Address, now_s: float) -> None:
        c = self._c
        n = len(data)
        i = 0
        while i < n:
            b = data[i]
            if b == 0xFD:
                if n - i < 12:
                    c.truncated += 1
                    return
                flags = data[i + 2]
                if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
                    c.malformed += 1  # unknown incompatibility flags: not a frame we can read
                    i = self._next_magic(data, i + 1)
                    if i < 0:
                        return
                    continue
                flen = 12 + data[i + 1] + (_SIGNATURE_LEN if flags & 1 else 0)
            elif b == 0xFE:
                if n - i < 8:
                    c.truncated += 1
                    return
                flen = 8 + data[i + 1]
            else:
                c.malformed += 1
                i = self._next_magic(data, i + 1)
                if i < 0:
                    return
                continue
            if i + flen > n:
                c.truncated += 1
                i = self._next_magic(data, i + 1)
                if i < 0:
                    return
                continue
            frame = data[i : i + flen]
            verdict = self._accept_frame(frame, addr, now_s)
            if verdict == "bad_crc":
                # a false start (or a corrupted frame): resynchronise on the next magic byte
                i = self._next_magic(data, i + 1)
                if i < 0:
                    return
                continue
            i += flen

    def _accept_frame(self, frame: bytes, addr: Address, now_s: float) -> str | None:
        """Decode, filter and handle one delimited frame; ``"bad_crc"`` to resynchronise."""
        c = self._c
        try:
            msg = _fast_decode(frame)
            if msg is _BAD_CRC:
                c.bad_crc += 1
                return "bad_crc"
            if msg is None:
                msg = self._decoder.decode(bytearray(frame))
        except mavlink.MAVError as exc:
            reason = str(getattr(exc, "message", exc))
            if "CRC" in reason:
                c.bad_crc += 1
                return "bad_crc"
            c.malformed += 1
            return None
        except Exception:  # anything a hostile payload provokes
            c.malformed += 1
            return None
        if frame[0] == 0xFD:
            src_sys, src_comp = frame[5], frame[6]
        else:
            src_sys, src_comp = frame[3], frame[4]
        if src_sys != self.vehicle_id or (src_sys == self._sysid and src_comp == self._compid):
            c.foreign_system += 1
            return None
        if self._key is not None and not self._signature_ok(frame, src_sys, src_comp):
            return None
        if isinstance(msg, mavlink.MAVLink_unknown):
            c.unknown_message += 1
            return None
        c.rx_frames += 1
        last = self._last_rx_s
        if self.url.mode == "udpin" and self._remote != addr:
            # Follow the vehicle to a new address only once the current one has gone silent:
            # a stray (unsigned) frame with the vehicle's id must not redirect our setpoints.
            if self._remote is None or last is None or now_s - last > self.settings.link_timeout_s:
                self._remote = addr
            else:
                c.other_address += 1
        if last is not None and now_s - last > self.settings.link_timeout_s and self.identified:
            c.reconnects += 1
            log.info("vehicle %d: telemetry back after %.1f s", self.vehicle_id, now_s - last)
            self._on_connect(now_s, reboot=False)
        self._last_rx_s = now_s
        self._dirty = True
        self._record(frame)
        for cb in list(self._callbacks):
            try:
                cb(frame)
            except Exception:  # a callback's bug must not stop the link
                c.callback_errors += 1
                log.exception("vehicle %d: on_frame callback failed", self.vehicle_id)
        handler = self._handlers.get(msg.get_msgId())
        if handler is not None:
            try:
                handler(msg, now_s)
            except Exception:  # survive, count, log
                c.handler_errors += 1
                log.exception("vehicle %d: error handling %s", self.vehicle_id, msg.get_type())
        return None

    def _signature_ok(self, frame: bytes, src_sys: int, src_comp: int) -> bool:
        """Check a frame's signature (key, then timestamp freshness per stream)."""
        c = self._c
        if frame[0] == 0xFE or not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED:
            c.unsigned_rejected += 1
            return False
        assert self._key is not None
        if hashlib.sha256(self._key + frame[:-6]).digest()[:6] != frame[-6:]:
            c.bad_signature += 1
            return False
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        key = (link_id, src_sys, src_comp)
        last = self._stream_ts.get(key)
        own = self._mav.signing.timestamp
        if (last is not None and ts <= last) or (last is None and ts + _NEW_STREAM_TOLERANCE < own):
            c.bad_signature += 1  # replayed or stale
            return False
        self._stream_ts[key] = ts
        self._mav.signing.timestamp = max(own, ts)
        return True

    # ------------------------------------------------------------------ telemetry handlers

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        if msg.get_srcComponent() != self._ap_comp:
            return  # a camera, gimbal, ... of the vehicle
        if msg.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            flavour = Flavour.PX4
        elif msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            flavour = Flavour.ARDUPILOT
        else:
            self._c.ignored_heartbeats += 1
            return
        self._autopilot_type = msg.autopilot
        self._base_mode = msg.base_mode
        if self._custom_mode != msg.custom_mode or self.flavour is not flavour:
            log.info("vehicle %d: mode %s", self.vehicle_id, _mode_name(flavour, msg.custom_mode))
        self._custom_mode = msg.custom_mode
        if not self.identified or self.flavour is not flavour:
            self.flavour = flavour
            self.identified = True
            log.info("vehicle %d: %s autopilot", self.vehicle_id, flavour.value)
            self._on_connect(now_s, reboot=False)

    def _check_boot_time(self, time_boot_ms: int, now_s: float) -> None:
        prev = self._boot_ms_max
        st = self.settings
        # How far this sample lags the vehicle clock as tracked on the link clock (−inf until
        # the first LOCAL_POSITION_NED): a delay on a live link, the old uptime after a reboot.
        lag_s = now_s - self._boot_offset_s - time_boot_ms / 1000.0
        if prev is not None and (
            time_boot_ms + st.reboot_backstep_s * 1000 < prev
            or (time_boot_ms < prev and lag_s > st.reboot_clock_lag_s)
        ):
            self._c.reboots += 1
            log.warning(
                "vehicle %d rebooted (time_boot_ms %d after %d)",
                self.vehicle_id,
                time_boot_ms,
                prev,
            )
            self._boot_ms_max = time_boot_ms
            self._origin = None
            self._home = None
            self._hover = None
            if self.identified:
                self._on_connect(now_s, reboot=True)
            return
        if prev is None or time_boot_ms > prev:
            self._boot_ms_max = time_boot_ms

    def _invalid(self, msg: Any) -> None:
        self._c.invalid_telemetry += 1
        log.debug("vehicle %d: invalid %s dropped", self.vehicle_id, msg.get_type())

    def _on_local_position(self, msg: Any, now_s: float) -> None:
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not all(math.isfinite(v) for v in values):
            self._invalid(msg)
            return
        self._check_boot_time(msg.time_boot_ms, now_s)
        self._position = (float(msg.x), float(msg.y), float(msg.z))
        self._velocity = (float(msg.vx), float(msg.vy), float(msg.vz))
        # When the vehicle measured it, on the link clock: its time_boot plus the smallest
        # (receive − time_boot) seen, i.e. the vehicle clock offset with the least delay. The
        # estimate creeps up at _CLOCK_DRIFT so that it follows a vehicle clock slower than
        # ours (crystals differ by tens of ppm: without it positions would read as stale
        # after an hour or two); each sample pulls it down to its own offset.
        #
        # A vehicle clock that steps back against ours and then keeps pace (a simulator that
        # lost real time under load: PX4 SITL without lockstep, tcpf-sim-vehicle's resyncs)
        # would make every later position read as late by the step, for good: after
        # _CLOCK_STEP_AFTER_S of samples that all lag by more than _CLOCK_STEP_S while the
        # vehicle clock advanced at our rate, the estimate moves to their least offset. A
        # backlog that grows (time_boot falling behind our clock) is not followed.
        boot_s = msg.time_boot_ms / 1000.0
        offset = now_s - boot_s
        crept = self._boot_offset_s
        if crept < math.inf:
            crept += _CLOCK_DRIFT * max(0.0, now_s - self._boot_offset_at_s)
        lagging = self._lagging
        if offset - crept <= _CLOCK_STEP_S:
            self._lagging = None
        elif lagging is None:
            self._lagging = (now_s, boot_s, offset)
        else:
            since, boot0, least = lagging
            least = min(least, offset)
            elapsed = now_s - since
            if elapsed >= _CLOCK_STEP_AFTER_S and boot_s - boot0 >= _CLOCK_STEP_PACE * elapsed:
                log.warning(
                    "vehicle %d: its clock fell %.2f s behind ours: followed",
                    self.vehicle_id,
                    least - crept,
                )
                self._c.clock_steps += 1
                crept = least
                self._lagging = None
            else:
                self._lagging = (since, boot0, least)
        self._boot_offset_s = min(crept, offset)
        self._boot_offset_at_s = now_s
        self._position_time_s = boot_s + self._boot_offset_s

    def _set_quaternion(self, msg: Any, q: tuple[float, float, float, float]) -> bool:
        norm = math.sqrt(sum(c * c for c in q)) if all(math.isfinite(c) for c in q) else _NAN
        if not 0.5 < norm < 1.5:
            self._invalid(msg)
            return False
        w, x, y, z = (c / norm for c in q)
        self._q = (w, x, y, z)
        return True

    def _on_attitude_quaternion(self, msg: Any, now_s: float) -> None:
        q = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
        if self._set_quaternion(msg, q):
            self._check_boot_time(msg.time_boot_ms, now_s)
            self._have_quaternion = True

    def _on_attitude(self, msg: Any, now_s: float) -> None:
        if not all(math.isfinite(v) for v in (msg.roll, msg.pitch, msg.yaw)):
            self._invalid(msg)
            return
        self._check_boot_time(msg.time_boot_ms, now_s)
        if self._have_quaternion:
            return
        cr, sr = math.cos(msg.roll / 2), math.sin(msg.roll / 2)
        cp, sp = math.cos(msg.pitch / 2), math.sin(msg.pitch / 2)
        cy, sy = math.cos(msg.yaw / 2), math.sin(msg.yaw / 2)
        q = (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
        self._set_quaternion(msg, q)

    def _on_extended_sys_state(self, msg: Any, now_s: float) -> None:
        if not 0 <= msg.landed_state <= mavlink.MAV_LANDED_STATE_LANDING:
            self._invalid(msg)
            return
        self._landed_state = int(msg.landed_state)

    def _set_battery(self, msg: Any, remaining: int) -> None:
        if remaining == -1:
            self._battery_pct = _NAN
        elif 0 <= remaining <= 100:
            self._battery_pct = float(remaining)
        else:
            self._invalid(msg)

    def _on_sys_status(self, msg: Any, now_s: float) -> None:
        self._set_battery(msg, msg.battery_remaining)

    def _on_battery_status(self, msg: Any, now_s: float) -> None:
        if msg.id == 0:
            self._set_battery(msg, msg.battery_remaining)

    def _geodetic(self, msg: Any) -> Geodetic | None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self._invalid(msg)
            return None
        return Geodetic(lat, lon, msg.altitude / 1000.0)

    def _on_gps_global_origin(self, msg: Any, now_s: float) -> None:
        g = self._geodetic(msg)
        if g is not None:
            self._origin = g
            self._wanted_msgs.pop(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, None)

    def _on_home_position(self, msg: Any, now_s: float) -> None:
        g = self._geodetic(msg)
        if g is not None:
            self._home = g
            self._wanted_msgs.pop(mavlink.MAVLINK_MSG_ID_HOME_POSITION, None)

    def _hover_param(self) -> str:
        return "MOT_THST_HOVER" if self.flavour is Flavour.ARDUPILOT else "MPC_THR_HOVER"

    def _on_param_value(self, msg: Any, now_s: float) -> None:
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", errors="replace")
        if str(pid).rstrip("\x00") != self._hover_param():
            return
        value = float(msg.param_value)
        if math.isfinite(value) and 0.0 < value < 1.0:
            self._hover = value
            self._param_wanted = None

    def _on_statustext(self, msg: Any, now_s: float) -> None:
        text = msg.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", errors="replace")
        self._status_texts.append((now_s, int(msg.severity), str(text).rstrip("\x00")))

    def _rebuild_state(self) -> None:
        self._dirty = False
        if self._position is None or not self.identified or self._last_rx_s is None:
            return
        flavour = self.flavour
        self._state = VehicleState(
            received_s=self._last_rx_s,
            position_time_s=self._position_time_s,
            position_ned_m=self._position,
            velocity_ned_m_s=self._velocity,
            q_wxyz=self._q,
            armed=bool(self._base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=self._custom_mode,
            mode=_mode_name(flavour, self._custom_mode),
            in_offboard=_in_offboard(flavour, self._custom_mode),
            landed_state=self._landed_state,
            battery_pct=self._battery_pct,
            ekf_origin=self._origin,
            home=self._home,
        )

    # ------------------------------------------------------------------ connect sequence

    def _on_connect(self, now_s: float, *, reboot: bool) -> None:
        """(Re)start the requests a new or returning vehicle needs."""
        for mid in self._interval_us:
            self._wanted_intervals[mid] = now_s
        for mid in (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mavlink.MAVLINK_MSG_ID_HOME_POSITION):
            self._wanted_msgs[mid] = now_s
        if reboot or self._hover is None:
            self._param_wanted = now_s
        if reboot:
            self._boot_offset_s = math.inf
            self._lagging = None

    def _service_wants(self, now_s: float) -> None:
        if not self.identified:
            return
        period = self.settings.request_period_s
        for mid, due in list(self._wanted_intervals.items()):
            if now_s >= due and mid not in self._setting_interval:
                self._wanted_intervals[mid] = now_s + period
                self._setting_interval.add(mid)
                cmd = MavCommand(
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    (float(mid), self._interval_us[mid], 0.0, 0.0, 0.0, 0.0, 0.0),
                    f"set interval of {mavlink.mavlink_map[mid].msgname}",
                )
                self._enqueue(_Pending(cmd.label, (cmd,), None, self._interval_done(mid)), now_s)
        for mid, due in list(self._wanted_msgs.items()):
            if now_s >= due and mid not in self._requesting:
                self._wanted_msgs[mid] = now_s + period
                self._requesting.add(mid)
                cmd = MavCommand(
                    mavlink.MAV_CMD_REQUEST_MESSAGE,
                    (float(mid), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                    f"request {mavlink.mavlink_map[mid].msgname}",
                )
                self._enqueue(_Pending(cmd.label, (cmd,), None, self._request_done(mid)), now_s)
        if self._param_wanted is not None and now_s >= self._param_wanted:
            self._param_wanted = now_s + period
            self._send(
                mavlink.MAVLink_param_request_read_message(
                    self.vehicle_id, self._ap_comp, self._hover_param().encode("ascii"), -1
                )
            )

    def _interval_done(self, mid: int) -> Callable[[CommandResult, float], None]:
        def done(result: CommandResult, now_s: float) -> None:
            self._setting_interval.discard(mid)
            if result.mav_result is not None:  # answered (accepted or refused): stop asking
                self._wanted_intervals.pop(mid, None)
                if not result.ok:
                    log.warning("%s", result.message)

        return done

    def _request_done(self, mid: int) -> Callable[[CommandResult, float], None]:
        def done(result: CommandResult, now_s: float) -> None:
            self._requesting.discard(mid)
            if result.mav_result == mavlink.MAV_RESULT_UNSUPPORTED:
                self._wanted_msgs.pop(mid, None)  # rely on the vehicle's own stream
            if result.mav_result is not None and not result.ok:
                log.info("%s", result.message)

        return done

    # ------------------------------------------------------------------ commands

    def _msg(self, name: str, outcome: str) -> str:
        return f"vehicle {self.vehicle_id}: {name} {outcome}"

    def _start_ticket(self, ticket: CommandTicket, now_s: float) -> None:
        name = ticket.command.value
        self._hold_followup_s = None  # a new command supersedes the BRAKE→LOITER follow-up
        if not self.identified:
            ticket.complete(
                CommandResult(False, None, self._msg(name, "refused: no HEARTBEAT from it yet"))
            )
            return
        try:
            steps = encode_command(
                self.flavour,
                ticket.command,
                ticket.argument,
                home_alt_m=self._home.alt_m if self._home is not None else None,
                custom_mode=self._custom_mode,
            )
        except ValueError as exc:
            ticket.complete(CommandResult(False, None, self._msg(name, f"refused: {exc}")))
            return
        on_done = None
        if (
            ticket.command is VehicleCommand.HOLD
            and self.flavour is Flavour.ARDUPILOT
            and self.settings.ardupilot_hold_loiter
        ):

            def on_done(result: CommandResult, done_s: float) -> None:
                if result.ok:
                    self._hold_followup_s = done_s

        self._enqueue(_Pending(name, steps, ticket, on_done), now_s)

    def _enqueue(self, p: _Pending, now_s: float) -> None:
        q = self._queues.setdefault(p.step.command, deque())
        q.append(p)
        if len(q) == 1:
            self._transmit(p, now_s)

    def _transmit(self, p: _Pending, now_s: float) -> None:
        step = p.step
        confirmation = min(p.attempts, 255)
        msg = mavlink.MAVLink_command_long_message(
            self.vehicle_id, self._ap_comp, step.command, confirmation, *step.params
        )
        if p.attempts == 0:
            self._c.commands_sent += 1
        else:
            self._c.command_retries += 1
        p.attempts += 1
        p.deadline_s = now_s + self.settings.command_timeout_s
        self._send(msg)

    def _service_commands(self, now_s: float) -> None:
        attempts = self.settings.command_attempts
        for q in list(self._queues.values()):
            if not q:
                continue
            p = q[0]
            if now_s < p.deadline_s:
                continue
            if not p.in_progress and p.attempts < attempts:
                self._transmit(p, now_s)
                continue
            self._c.command_timeouts += 1
            q.popleft()
            if p.in_progress:
                what = f"no final COMMAND_ACK within {self.settings.in_progress_timeout_s:g} s"
            else:
                total = attempts * self.settings.command_timeout_s
                what = f"no COMMAND_ACK after {attempts} attempts ({total:.1f} s)"
            if len(p.steps) > 1:
                what = f"{what} to {p.step.label}"
            result = CommandResult(False, None, self._msg(p.name, f"failed: {what}"))
            self._finish(p, result, now_s)
            if q:
                self._transmit(q[0], now_s)

    def _on_command_ack(self, msg: Any, now_s: float) -> None:
        if msg.target_system not in (0, self._sysid) or msg.target_component not in (
            0,
            self._compid,
        ):
            return  # the answer to someone else's command (e.g. an injected GCS frame)
        q = self._queues.get(msg.command)
        if not q or q[0].attempts == 0 or msg.get_srcComponent() != self._ap_comp:
            self._c.acks_unmatched += 1
            return
        p = q[0]
        result = int(msg.result)
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            p.in_progress = True
            p.deadline_s = now_s + self.settings.in_progress_timeout_s
            return
        q.popleft()
        if q:
            self._transmit(q[0], now_s)
        if result == mavlink.MAV_RESULT_ACCEPTED and p.index + 1 < len(p.steps):
            p.index += 1
            p.attempts = 0
            p.in_progress = False
            self._enqueue(p, now_s)
            return
        ok = result == mavlink.MAV_RESULT_ACCEPTED
        if ok:
            outcome = "accepted"
        elif len(p.steps) > 1:
            outcome = f"{_result_name(result)} at {p.step.label}"
        else:
            outcome = _result_name(result)
        self._finish(p, CommandResult(ok, result, self._msg(p.name, outcome)), now_s)

    def _finish(self, p: _Pending, result: CommandResult, now_s: float) -> None:
        if p.ticket is not None:
            p.ticket.complete(result)
            if not result.ok:
                log.info("%s", result.message)
        if p.on_done is not None:
            try:
                p.on_done(result, now_s)
            except Exception:
                log.exception("vehicle %d: completion of %s failed", self.vehicle_id, p.name)

    def _service_hold_followup(self, now_s: float) -> None:
        since = self._hold_followup_s
        if since is None:
            return
        if self.flavour is not Flavour.ARDUPILOT:
            self._hold_followup_s = None
            return
        brake = _AP["BRAKE"]
        elapsed = now_s - since
        if self._custom_mode != brake:
            if elapsed > 2.0:  # someone changed the mode meanwhile
                self._hold_followup_s = None
            return
        speed = math.hypot(self._velocity[0], self._velocity[1])
        if speed < 0.3 or elapsed > 5.0:
            self._hold_followup_s = None
            cmd = _set_mode_ardupilot("LOITER")
            self._enqueue(_Pending(cmd.label, (cmd,), None, None), now_s)
