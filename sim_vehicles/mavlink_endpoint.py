"""The MAVLink 2 endpoint of a simulated vehicle: PX4 SITL's UDP links, streams and protocols.

This is the one module of :mod:`sim_vehicles` that imports pymavlink. ``MAVLINK20=1`` is
put in the environment before the import (without it pymavlink's ``mavutil``
speaks MAVLink 1 and signing is a silent no-op); frames are built with the v2 dialect and
the import fails loudly if that dialect is not MAVLink 2.

Links (PX4 SITL, ``px4-rc.mavlink``). Each vehicle has two UDP sockets bound to
``bind_host`` (127.0.0.1 by default):

* offboard/API link: listens on ``14580 + i``, streams to ``14540 + i``, PX4's "onboard"
  stream rates (ATTITUDE 100 Hz, GLOBAL_POSITION_INT 50 Hz, ...);
* GCS link: listens on ``18570 + i``, streams to ``14550``, PX4's "normal" rates with the
  SITL overrides (ATTITUDE, LOCAL_POSITION_NED, ... at 50 Hz).

Any peer that sends a valid frame to a listening port is added to that link's peers and
receives its stream too (peers silent for ``peer_timeout_s`` are forgotten; the default
remote never is). Replies (COMMAND_ACK, PARAM_VALUE of a read, MISSION_*, TIMESYNC) go to
the peer that asked; streams, STATUSTEXT and PARAM_VALUE after a set go to every peer.

Input is parsed per datagram: frames are delimited here, decoded by pymavlink, and every
failure (garbage, truncated frame, bad CRC, unknown message, unsigned or badly signed frame
when a key is set, wrong target system, invalid setpoint, ...) is dropped and counted in
:class:`EndpointCounters`; nothing raised by decoding or handling leaves :meth:`service`.

Signing (MAVLink 2): with a :class:`SigningConfig`, outgoing frames are signed (link id 0
for the offboard link, 1 for the GCS link, timestamp kept at least at the wall clock) and
incoming frames must be signed with the key, except RADIO_STATUS (PX4's rule); replayed or
stale timestamps are refused by pymavlink's per-stream check.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # must precede any pymavlink import

import errno
import hashlib
import heapq
import inspect
import logging
import math
import operator
import socket
import struct
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicles.autopilot import SetpointResult
from sim_vehicles.parameters import ParamSetResult
from sim_vehicles.px4 import FlightMode, MainMode, MavResult, base_mode_flags
from sim_vehicles.vehicle import SimVehicle, TelemetryView
from tcpf_core.frames import Geodetic
from tcpf_core.ports import PortInUseError, VehiclePorts
from tcpf_core.setpoints import AttitudeMask, AttitudeTarget, PositionTarget
from tcpf_core.signing_keys import load_signing_key, parse_signing_key

if mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pragma: no cover - guards the import above
    raise ImportError("pymavlink's v20 dialect is not MAVLink 2; check the installation")

__all__ = [
    "GCS_LINK_NORMAL_RATES_HZ",
    "GCS_LINK_RATES_HZ",
    "ONBOARD_LINK_RATES_HZ",
    "EndpointCounters",
    "MavlinkEndpoint",
    "SigningConfig",
    "load_signing_key",
    "parse_signing_key",
]

log = logging.getLogger(__name__)

COMPONENT_ID = 1
"""MAV_COMP_ID_AUTOPILOT1."""

ONBOARD_LINK_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_RAW_INT": 10.0,
    "HOME_POSITION": 0.5,
    "GPS_GLOBAL_ORIGIN": 1.0,
    "BATTERY_STATUS": 0.5,
    "HIGHRES_IMU": 50.0,
    "SYSTEM_TIME": 1.0,
    "TIMESYNC": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "VFR_HUD": 10.0,
}
"""Default stream rates of the offboard/API link (PX4 ``MAVLINK_MODE_ONBOARD``; GPS_RAW_INT
is "every GPS update" there, 10 Hz in SITL)."""

GCS_LINK_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_RAW_INT": 1.0,
    "HOME_POSITION": 0.5,
    "GPS_GLOBAL_ORIGIN": 1.0,
    "BATTERY_STATUS": 0.5,
    "ATTITUDE_TARGET": 50.0,
    "POSITION_TARGET_LOCAL_NED": 50.0,
    "VFR_HUD": 4.0,
}
"""Default stream rates of the GCS link (PX4 ``MAVLINK_MODE_NORMAL`` with the 50 Hz
overrides of ``px4-rc.mavlink``)."""

GCS_LINK_NORMAL_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 1.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 1.0,
    "HOME_POSITION": 0.5,
    "GPS_GLOBAL_ORIGIN": 1.0,
    "BATTERY_STATUS": 0.5,
    "ATTITUDE_TARGET": 2.0,
    "POSITION_TARGET_LOCAL_NED": 1.5,
    "VFR_HUD": 4.0,
}
"""PX4 ``MAVLINK_MODE_NORMAL`` rates without the SITL overrides (a telemetry radio's link):
an option for hosts of many vehicles, where the 50 Hz GCS streams dominate the CPU."""

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
"""AUTOPILOT_VERSION.capabilities (what is implemented here, a subset of PX4's)."""

FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF
"""Reported as PX4 v1.15.0 release (major << 24 | minor << 16 | patch << 8 | type)."""

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
_PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK

_MAX_DATAGRAMS_PER_SERVICE = 256
_DATAGRAM_BYTES = 1400
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_NAN = float("nan")


# --------------------------------------------------------------------------- signing


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing of a vehicle's links."""

    key: bytes
    """The 32-byte secret key."""
    unsigned_accepted: frozenset[int] = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
    """Message ids accepted unsigned (PX4: RADIO_STATUS only)."""

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(self.key)}")


def _signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp: units of 10 µs since 2015-01-01 00:00 UTC."""
    return max(0, int((unix_s - 1420070400.0) * 100_000))


# --------------------------------------------------------------------------- counters


@dataclass(frozen=True)
class EndpointCounters:
    """What an endpoint received, sent and dropped (every drop is counted once)."""

    datagrams_in: int = 0
    """UDP datagrams received."""
    frames_in: int = 0
    """Frames decoded and accepted."""
    malformed: int = 0
    """Byte runs that were no frame (garbage before a magic byte, undecodable payloads)."""
    truncated: int = 0
    """Frames cut short by the end of their datagram."""
    bad_crc: int = 0
    """Frames with a wrong checksum."""
    unknown_message: int = 0
    """Frames of message ids not in the common dialect."""
    unsigned_rejected: int = 0
    """Unsigned frames refused because signing is on."""
    bad_signature: int = 0
    """Signed frames refused: wrong key, replayed or stale timestamp."""
    wrong_target: int = 0
    """Commands, setpoints, parameter and mission requests for another system/component."""
    invalid_setpoint: int = 0
    """Setpoints refused: NaN/inf, out of range, nothing to control, unsupported mask."""
    unsupported_frame: int = 0
    """Setpoints in a coordinate frame that is not implemented."""
    unhandled_message: int = 0
    """Valid messages this vehicle does not act on (e.g. MANUAL_CONTROL)."""
    handler_errors: int = 0
    """Messages whose handling raised (a bug: logged, counted, survived)."""
    commands: int = 0
    """COMMAND_LONG/COMMAND_INT/SET_MODE handled (acknowledged)."""
    commands_unsupported: int = 0
    """Commands acknowledged UNSUPPORTED."""
    params_rejected: int = 0
    """PARAM_SET refused (unknown, read-only, out of range, ...)."""
    messages_out: int = 0
    """Frames sent (counting each destination)."""
    send_errors: int = 0
    """sendto() failures."""

    @property
    def dropped(self) -> int:
        """Every frame or byte run dropped on input."""
        return (
            self.malformed
            + self.truncated
            + self.bad_crc
            + self.unknown_message
            + self.unsigned_rejected
            + self.bad_signature
            + self.wrong_target
            + self.invalid_setpoint
            + self.unsupported_frame
        )

    def as_dict(self) -> dict[str, int]:
        """Field name → value."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class _Counts:
    __slots__ = tuple(f.name for f in fields(EndpointCounters))

    def __init__(self) -> None:
        for n in self.__slots__:
            setattr(self, n, 0)

    def freeze(self) -> EndpointCounters:
        return EndpointCounters(**{n: getattr(self, n) for n in self.__slots__})


# --------------------------------------------------------------------------- links

Address = tuple[str, int]


class _Link:
    """One UDP socket with its peers, stream schedule and MAVLink (signing) state."""

    def __init__(
        self,
        name: str,
        link_id: int,
        sock: socket.socket,
        default_remote: Address,
        rates_hz: dict[str, float],
        sysid: int,
        signing: SigningConfig | None,
        unix_now_s: float,
        phase: float,
    ) -> None:
        self.name = name
        self.sock = sock
        self.port: int = sock.getsockname()[1]
        self.default_remote = default_remote
        self.peers: dict[Address, float] = {}
        self._dests: list[Address] | None = None
        self.out: list[bytes] = []
        self.out_len = 0
        self.out_frames = 0
        self.mav = mavlink.MAVLink(None, sysid, COMPONENT_ID)
        self.mav.robust_parsing = False
        self.signing = signing
        if signing is not None:
            s = self.mav.signing
            s.secret_key = signing.key
            s.link_id = link_id
            s.sign_outgoing = True
            s.timestamp = _signing_timestamp(unix_now_s)
            accepted = signing.unsigned_accepted
            s.allow_unsigned_callback = lambda _mav, msg_id: msg_id in accepted
        self.default_rates_hz = dict(rates_hz)
        self.interval_s: dict[str, float] = {n: 1.0 / r for n, r in rates_hz.items() if r > 0}
        self.next_due: dict[str, float] = {}
        self.phase = phase

    def destinations(self) -> list[Address]:
        """The default remote, then every learned peer (cached until peers change)."""
        if self._dests is None:
            self._dests = [self.default_remote]
            self._dests.extend(a for a in self.peers if a != self.default_remote)
        return self._dests

    def touch(self, addr: Address, unix_now: float) -> None:
        """Record traffic from ``addr`` (a new peer starts receiving the streams)."""
        if addr not in self.peers:
            self._dests = None
        self.peers[addr] = unix_now

    def forget(self, addr: Address) -> None:
        """Stop streaming to a learned peer."""
        del self.peers[addr]
        self._dests = None


_CRC = struct.Struct("<H")
_SIG_PREFIX = struct.Struct("<BQ")
_crc16 = getattr(mavlink, "mcrf4xx", None)


def _x25(data: bytes) -> int:
    if _crc16 is not None:
        return _crc16(data, 0xFFFF)
    return mavlink.x25crc(data).crc


@dataclass(frozen=True)
class _WireSpec:
    msg_id: int
    crc_extra: bytes
    """The CRC_EXTRA byte."""
    header_tail: bytes
    """Header bytes after the sequence number: system, component, message id."""
    packer: struct.Struct
    fields: tuple[tuple[str, int], ...]
    """(name, array length) in wire order."""
    arg_index: tuple[int, ...]
    """For each wire field, its position among the constructor arguments."""
    reorder: Callable[[tuple[Any, ...]], tuple[Any, ...]] | None
    """Constructor arguments → wire order, when no field is an array (None: identity)."""
    has_arrays: bool
    """Some field is an array (flattened one by one)."""
    defaults: tuple[Any, ...]
    """Constructor defaults (extension fields), aligned with the declared fields."""


_WIRE: dict[tuple[type, int, int], _WireSpec | None] = {}


class _Out(NamedTuple):
    """A telemetry message as (pymavlink class, constructor arguments): no object built."""

    cls: type
    args: tuple[Any, ...]

    def get_type(self) -> str:
        return str(self.cls.msgname)


def _wire_spec(cls: type, mav: Any) -> _WireSpec | None:
    """How to serialise a pymavlink message class without its per-message overhead.

    ``None`` for classes with character arrays (those go through pymavlink's own pack).
    """
    key = (cls, mav.srcSystem, mav.srcComponent)
    if key in _WIRE:
        return _WIRE[key]
    spec: _WireSpec | None = None
    fmt = cls.unpacker.format
    if "s" not in fmt and "c" not in fmt:
        declared = list(cls.fieldnames)
        index = tuple(declared.index(n) for n in cls.ordered_fieldnames)
        has_arrays = any(n != 1 for n in cls.lengths)
        identity = index == tuple(range(len(declared)))
        spec = _WireSpec(
            msg_id=cls.id,
            crc_extra=bytes((cls.crc_extra,)),
            header_tail=struct.pack(
                "<BBHB", mav.srcSystem, mav.srcComponent, cls.id & 0xFFFF, cls.id >> 16
            ),
            packer=cls.unpacker,
            fields=tuple(zip(cls.ordered_fieldnames, cls.lengths, strict=True)),
            arg_index=index,
            reorder=None if identity or has_arrays else operator.itemgetter(*index),
            has_arrays=has_arrays,
            defaults=tuple(inspect.signature(cls.__init__).parameters[n].default for n in declared),
        )
    _WIRE[key] = spec
    return spec


def _payload(msg: Any, mav: Any) -> tuple[_WireSpec, bytes] | None:
    """(wire spec, MAVLink 2 payload with trailing zeros stripped), or None to delegate."""
    out = msg if type(msg) is _Out else None
    spec = _wire_spec(out.cls if out is not None else type(msg), mav)
    if spec is None:
        return None
    values: Any
    if out is not None:
        args = out.args
        if len(args) < len(spec.defaults):
            args = args + spec.defaults[len(args) :]
        if not spec.has_arrays:
            values = args if spec.reorder is None else spec.reorder(args)
        else:
            values = []
            for (_, n), k in zip(spec.fields, spec.arg_index, strict=True):
                if n == 1:
                    values.append(args[k])
                else:
                    values.extend(args[k][:n])
    else:
        values = []
        for name, n in spec.fields:
            v = getattr(msg, name)
            if n == 1:
                values.append(v)
            else:
                values.extend(v[:n])
    return spec, spec.packer.pack(*values).rstrip(b"\x00") or b"\x00"


_HEADER = struct.Struct("<BBBB")  # length, incompat flags, compat flags, sequence
_MISSING = object()


def _frame_payload_signed(link: _Link, spec: _WireSpec, payload: bytes, seq: int) -> bytes:
    """A signed MAVLink 2 frame of ``payload`` with sequence number ``seq``."""
    signing = link.mav.signing
    body = (
        bytes((253, len(payload), mavlink.MAVLINK_IFLAG_SIGNED, 0, seq))
        + spec.header_tail
        + payload
    )
    buf = body + _CRC.pack(_x25(body[1:] + spec.crc_extra))
    buf += _SIG_PREFIX.pack(signing.link_id, signing.timestamp)[:7]
    buf += hashlib.sha256(signing.secret_key + buf).digest()[:6]
    signing.timestamp += 1
    return buf


def _frame_payload(link: _Link, spec: _WireSpec, payload: bytes) -> bytes:
    """Header, CRC and (if signing) signature around a payload, for ``link``."""
    mav = link.mav
    signing = mav.signing
    signed = signing.sign_outgoing
    seq = mav.seq
    mav.seq = (seq + 1) % 256
    body = (
        bytes((253, len(payload), mavlink.MAVLINK_IFLAG_SIGNED if signed else 0, 0, seq))
        + spec.header_tail
        + payload
    )
    buf = body + _CRC.pack(_x25(body[1:] + spec.crc_extra))
    if signed:
        buf += _SIG_PREFIX.pack(signing.link_id, signing.timestamp)[:7]
        buf += hashlib.sha256(signing.secret_key + buf).digest()[:6]
        signing.timestamp += 1
    return buf


def _frame(link: _Link, msg: Any) -> bytes:
    """The MAVLink 2 frame of ``msg`` on ``link`` (sequence number and signature included).

    Byte-for-byte what pymavlink's ``msg.pack(link.mav)`` produces, without its per-call
    objects; messages with character arrays are delegated to pymavlink.
    """
    packed = _payload(msg, link.mav)
    if packed is None:
        if type(msg) is _Out:
            msg = msg.cls(*msg.args)
        buf = msg.pack(link.mav)
        link.mav.seq = (link.mav.seq + 1) % 256
        return buf
    return _frame_payload(link, *packed)


# --------------------------------------------------------------------------- the endpoint


class MavlinkEndpoint:
    """PX4 SITL-compatible MAVLink 2 I/O for one :class:`SimVehicle`.

    Parameters
    ----------
    vehicle
        The vehicle (its id is the MAVLink system id).
    ports
        Its four ports (``tcpf_core.ports.PortPlan.vehicle``).
    bind_host
        Address the listening sockets bind to.
    remote_host
        Host of the default remotes (where MAVSDK / QGroundControl listen).
    signing
        Signing configuration, ``None`` for unsigned MAVLink 2.
    unix_clock
        Wall clock (Unix seconds) for SYSTEM_TIME and signing timestamps.
    peer_timeout_s
        Wall-clock silence after which a learned peer stops receiving streams.
    gcs_rates_hz
        Stream rates of the GCS link (default :data:`GCS_LINK_RATES_HZ`, PX4 SITL's).
    """

    def __init__(
        self,
        vehicle: SimVehicle,
        ports: VehiclePorts,
        *,
        bind_host: str = "127.0.0.1",
        remote_host: str = "127.0.0.1",
        signing: SigningConfig | None = None,
        unix_clock: Callable[[], float],
        peer_timeout_s: float = 30.0,
        gcs_rates_hz: dict[str, float] | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.ports = ports
        self.sysid = vehicle.vehicle_id
        self._clock = unix_clock
        self._peer_timeout = peer_timeout_s
        self._c = _Counts()
        self._signing = signing
        self._param_queue: list[tuple[_Link, Address, int]] = []
        self._statustext_id = 0
        self.load_permille = 0
        """Main-loop load reported in SYS_STATUS (set by the host loop), 0..1000."""
        self.datagrams_sent: dict[int, int] = {}
        """Destination UDP port → datagrams sent there (the fleet clock's ledger)."""
        self.datagrams_received: dict[int, int] = {}
        """Listening UDP port → datagrams read from it (the fleet clock's ledger)."""
        self._next_expiry = 0.0
        self._schedule: list[tuple[float, int, str]] = []
        self._schedule_dirty = True
        self._specs: dict[type, _WireSpec | None] = {}
        now = unix_clock()
        phase = (vehicle.instance * 0.6180339887) % 1.0
        socks: list[socket.socket] = []
        try:
            off_sock = self._bind(bind_host, ports.offboard_listen, "offboard link")
            socks.append(off_sock)
            gcs_sock = self._bind(bind_host, ports.gcs_listen, "GCS link")
            socks.append(gcs_sock)
        except BaseException:
            for s in socks:
                s.close()
            raise
        self.links = (
            _Link(
                "offboard",
                0,
                off_sock,
                (remote_host, ports.offboard_remote),
                ONBOARD_LINK_RATES_HZ,
                self.sysid,
                signing,
                now,
                phase,
            ),
            _Link(
                "gcs",
                1,
                gcs_sock,
                (remote_host, ports.gcs_remote),
                GCS_LINK_RATES_HZ if gcs_rates_hz is None else gcs_rates_hz,
                self.sysid,
                signing,
                now,
                phase,
            ),
        )
        self._handlers: dict[int, Callable[[_Link, Address, Any], None]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_ignored,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            mavlink.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_position_target,
            mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._on_attitude_target,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            mavlink.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
            mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_mission_request_item,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_mission_request_item,
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            mavlink.MAVLINK_MSG_ID_PING: self._on_ping,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: self._on_ignored,
            mavlink.MAVLINK_MSG_ID_RADIO_STATUS: self._on_ignored,
        }
        self._builders: dict[str, Callable[[TelemetryView], Any]] = {
            "HEARTBEAT": self._heartbeat,
            "SYS_STATUS": self._sys_status,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "LOCAL_POSITION_NED": self._local_position_ned,
            "GLOBAL_POSITION_INT": self._global_position_int,
            "GPS_RAW_INT": self._gps_raw_int,
            "HOME_POSITION": self._home_position,
            "GPS_GLOBAL_ORIGIN": self._gps_global_origin,
            "BATTERY_STATUS": self._battery_status,
            "HIGHRES_IMU": self._highres_imu,
            "SYSTEM_TIME": self._system_time,
            "TIMESYNC": self._timesync_request,
            "ATTITUDE_TARGET": self._attitude_target,
            "POSITION_TARGET_LOCAL_NED": self._position_target,
            "VFR_HUD": self._vfr_hud,
            "AUTOPILOT_VERSION": self._autopilot_version,
        }
        self._msg_ids: dict[int, str] = {
            getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n for n in self._builders
        }
        self._streamable = set(ONBOARD_LINK_RATES_HZ) | set(GCS_LINK_RATES_HZ) | {"HIGHRES_IMU"}
        self._warm_up()

    def _warm_up(self) -> None:
        """Resolve every message's wire spec now, not in the first real-time ticks (20
        co-hosted vehicles otherwise spend > 10 ms of their first tick on it)."""
        view = self.vehicle.telemetry_view()
        mav = self.links[0].mav
        for build in self._builders.values():
            msg = build(view)
            if type(msg) is _Out and msg.cls not in self._specs:
                self._specs[msg.cls] = _wire_spec(msg.cls, mav)

    @staticmethod
    def _bind(host: str, port: int, purpose: str) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Room for bursts (many clients, a flood) while the loop is busy stepping.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            s.bind((host, port))
        except OSError as exc:
            s.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(port, purpose) from exc
            raise
        s.setblocking(False)
        return s

    # ------------------------------------------------------------------ public

    @property
    def counters(self) -> EndpointCounters:
        """A snapshot of the counters."""
        return self._c.freeze()

    def sockets(self) -> list[socket.socket]:
        """The listening sockets (for ``select``)."""
        return [link.sock for link in self.links]

    def close(self) -> None:
        """Close both sockets."""
        for link in self.links:
            link.sock.close()

    def poll(self, sock: socket.socket | None = None) -> None:
        """Receive and handle the pending datagrams of ``sock`` (default: both sockets).

        Never raises on input: every bad frame is dropped and counted.
        """
        unix_now = self._clock()
        for link in self.links:
            if sock is not None and link.sock is not sock:
                continue
            if self._signing is not None:
                s = link.mav.signing
                s.timestamp = max(s.timestamp, _signing_timestamp(unix_now))
            got = 0
            for _ in range(_MAX_DATAGRAMS_PER_SERVICE):
                try:
                    data, addr = link.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:
                    # e.g. ECONNREFUSED from an ICMP error of an earlier send: not fatal.
                    log.debug("recvfrom on %s link: %s", link.name, exc)
                    break
                got += 1
                self._handle_datagram(link, data, addr, unix_now)
            if got:
                rx = self.datagrams_received
                rx[link.port] = rx.get(link.port, 0) + got

    def send_due(self, *, flush: bool = True) -> None:
        """Send what is due at the vehicle's time: streams, STATUSTEXT, queued parameters.

        Frames for a link's peers are queued; ``flush`` sends the queue now (as datagrams of
        several frames). A host loop may call this after every physics step with
        ``flush=False`` and :meth:`flush` once per loop iteration.
        """
        if self._signing is not None:
            ts = _signing_timestamp(self._clock())
            for link in self.links:
                s = link.mav.signing
                s.timestamp = max(s.timestamp, ts)
        t = self.vehicle.time_s
        if t >= self._next_expiry:
            self._next_expiry = t + 1.0
            unix_now = self._clock()
            for link in self.links:
                self._expire_peers(link, unix_now)
        if self._param_queue:
            self._send_param_queue()
        if self.vehicle.autopilot.events:
            self._send_events()
        self._send_streams()
        if flush:
            self.flush()

    def flush(self) -> None:
        """Send the queued frames of both links."""
        for link in self.links:
            if link.out:
                self._flush(link)

    def service(self) -> None:
        """:meth:`poll` both sockets, then :meth:`send_due`."""
        self.poll()
        self.send_due()

    # ------------------------------------------------------------------ input

    def _handle_datagram(self, link: _Link, data: bytes, addr: Address, unix_now: float) -> None:
        c = self._c
        c.datagrams_in += 1
        n = len(data)
        i = 0
        signing = self._signing
        while i < n:
            b = data[i]
            if b == 0xFD:
                if n - i < 12:
                    c.truncated += 1
                    return
                flen = 12 + data[i + 1] + (_SIGNATURE_LEN if data[i + 2] & 1 else 0)
            elif b == 0xFE:
                if n - i < 8:
                    c.truncated += 1
                    return
                flen = 8 + data[i + 1]
            else:
                j1 = data.find(b"\xfd", i + 1)
                j2 = data.find(b"\xfe", i + 1)
                js = [j for j in (j1, j2) if j >= 0]
                c.malformed += 1
                if not js:
                    return
                i = min(js)
                continue
            if i + flen > n:
                c.truncated += 1
                i += 1
                continue
            frame = data[i : i + flen]
            verdict = self._check_signature(frame) if signing is not None else None
            if verdict == "unsigned":
                c.unsigned_rejected += 1
                i += flen
                continue
            if verdict == "bad":
                c.bad_signature += 1
                i += flen
                continue
            try:
                msg = link.mav.decode(bytearray(frame))
            except mavlink.MAVError as exc:
                reason = str(exc.message if hasattr(exc, "message") else exc)
                if "CRC" in reason:
                    c.bad_crc += 1
                    i += 1  # a false start: resynchronise on the next magic byte
                    continue
                if "signature" in reason:
                    c.bad_signature += 1
                else:
                    c.malformed += 1
                i += flen
                continue
            except Exception:
                c.malformed += 1
                i += flen
                continue
            i += flen
            if isinstance(msg, mavlink.MAVLink_unknown):
                c.unknown_message += 1
                continue
            c.frames_in += 1
            link.touch(addr, unix_now)
            handler = self._handlers.get(msg.get_msgId())
            if handler is None:
                c.unhandled_message += 1
                continue
            try:
                handler(link, addr, msg)
            except Exception:
                c.handler_errors += 1
                log.exception("error handling %s from %s", msg.get_type(), addr)

    def _check_signature(self, frame: bytes) -> str | None:
        """``"unsigned"``/``"bad"`` if the frame must be refused before decoding, else None."""
        assert self._signing is not None
        if frame[0] == 0xFE or not frame[2] & 1:
            msg_id = frame[5] if frame[0] == 0xFE else frame[7] | frame[8] << 8 | frame[9] << 16
            return None if msg_id in self._signing.unsigned_accepted else "unsigned"
        h = hashlib.sha256()
        h.update(self._signing.key)
        h.update(frame[:-6])
        return None if h.digest()[:6] == frame[-6:] else "bad"

    def _expire_peers(self, link: _Link, unix_now: float) -> None:
        if not link.peers:
            return
        limit = unix_now - self._peer_timeout
        for addr in [a for a, t in link.peers.items() if t < limit]:
            link.forget(addr)

    def _for_us(self, target_system: int, target_component: int, *, broadcast: bool) -> bool:
        sys_ok = target_system == self.sysid or (broadcast and target_system == 0)
        comp_ok = target_component in (0, COMPONENT_ID)
        if not (sys_ok and comp_ok):
            self._c.wrong_target += 1
            return False
        return True

    def _on_ignored(self, link: _Link, addr: Address, msg: Any) -> None:
        return

    # ------------------------------------------------------------------ output

    def _send(self, link: _Link, msg: Any, dests: list[Address] | None = None) -> None:
        """Frame ``msg``; send it to ``dests`` now, or queue it for all of the link's peers.

        Queued frames are sent by :meth:`_flush` as few datagrams (several MAVLink frames
        per datagram, at most ``_DATAGRAM_BYTES``), as PX4 does each loop iteration.
        """
        try:
            buf = _frame(link, msg)
        except Exception:  # a value out of a field's range: skip, count
            self._c.send_errors += 1
            log.exception("cannot pack %s", msg.get_type())
            return
        if dests is None:
            if link.out_len + len(buf) > _DATAGRAM_BYTES:
                self._flush(link)
            link.out.append(buf)
            link.out_len += len(buf)
            link.out_frames += 1
            return
        self._sendto(link, buf, dests, 1)

    def _sendto(self, link: _Link, buf: bytes, dests: list[Address], frames: int) -> None:
        sock = link.sock
        c = self._c
        sent = self.datagrams_sent
        for addr in dests:
            try:
                sock.sendto(buf, addr)
                c.messages_out += frames
                sent[addr[1]] = sent.get(addr[1], 0) + 1
            except OSError:
                c.send_errors += 1

    def _flush(self, link: _Link) -> None:
        if link.out:
            self._sendto(link, b"".join(link.out), link.destinations(), link.out_frames)
            link.out.clear()
            link.out_len = 0
            link.out_frames = 0

    def _rebuild_schedule(self, t: float) -> None:
        heap: list[tuple[float, int, str]] = []
        for li, link in enumerate(self.links):
            for name, interval in link.interval_s.items():
                due = link.next_due.get(name)
                if due is None:
                    due = link.next_due[name] = t + link.phase * interval
                heap.append((due, li, name))
        heapq.heapify(heap)
        self._schedule = heap
        self._schedule_dirty = False

    def _send_streams(self) -> None:
        t = self.vehicle.time_s
        if self._schedule_dirty:
            self._rebuild_schedule(t)
        heap = self._schedule
        horizon = t + 1e-9
        if not heap or heap[0][0] > horizon:
            return
        view: TelemetryView | None = None
        built: dict[str, tuple[_WireSpec, bytes] | Any] = {}
        links = self.links
        builders = self._builders
        pop, push = heapq.heappop, heapq.heappush
        while heap and heap[0][0] <= horizon:
            due, li, name = pop(heap)
            link = links[li]
            interval = link.interval_s[name]
            nxt = due + interval if t - due < interval else t + interval
            link.next_due[name] = nxt
            push(heap, (nxt, li, name))
            packed = built.get(name)
            if packed is None:
                if view is None:
                    view = self.vehicle.telemetry_view()
                msg = builders[name](view)
                # One payload for both links; only the header, CRC and signature differ.
                packed = built[name] = self._pack(msg, link.mav)
            if type(packed) is tuple:
                spec, payload = packed
                mav = link.mav
                signing = mav.signing
                seq = mav.seq
                mav.seq = (seq + 1) % 256
                if signing.sign_outgoing:
                    buf = _frame_payload_signed(link, spec, payload, seq)
                else:
                    body = _HEADER.pack(len(payload), 0, 0, seq) + spec.header_tail + payload
                    buf = b"\xfd" + body + _CRC.pack(_x25(body + spec.crc_extra))
                if link.out_len + len(buf) > _DATAGRAM_BYTES:
                    self._flush(link)
                link.out.append(buf)
                link.out_len += len(buf)
                link.out_frames += 1
            else:
                self._send(link, packed)

    def _pack(self, msg: Any, mav: Any) -> tuple[_WireSpec, bytes] | Any:
        """(wire spec, payload) of a stream message, or the message if pymavlink must pack it.

        :func:`_payload` with the wire spec of each message class looked up once.
        """
        if type(msg) is _Out:
            spec = self._specs.get(msg.cls, _MISSING)
            if spec is _MISSING:
                spec = self._specs[msg.cls] = _wire_spec(msg.cls, mav)
            if spec is not None and not spec.has_arrays:
                args = msg.args
                if len(args) < len(spec.defaults):
                    args = args + spec.defaults[len(args) :]
                values = args if spec.reorder is None else spec.reorder(args)
                return spec, spec.packer.pack(*values).rstrip(b"\x00") or b"\x00"
        return _payload(msg, mav) or msg

    def _send_events(self) -> None:
        events = self.vehicle.drain_events()
        for severity, text in events:
            raw = text.encode("utf-8", errors="replace")
            if len(raw) <= 50:
                chunks = [raw]
                ident = 0
            else:
                chunks = [raw[k : k + 50] for k in range(0, len(raw), 50)]
                self._statustext_id = self._statustext_id % 65535 + 1
                ident = self._statustext_id
            for seq, chunk in enumerate(chunks):
                for link in self.links:
                    self._send(
                        link, mavlink.MAVLink_statustext_message(int(severity), chunk, ident, seq)
                    )

    # ------------------------------------------------------------------ streams

    def _heartbeat(self, s: TelemetryView) -> Any:
        if s.armed:
            status = mavlink.MAV_STATE_CRITICAL if s.in_failsafe else mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return _Out(
            mavlink.MAVLink_heartbeat_message,
            (
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_PX4,
                base_mode_flags(s.flight_mode, s.armed),
                s.custom_mode,
                status,
                3,
            ),
        )

    def _sys_status(self, s: TelemetryView) -> Any:
        c = self._c
        present = _SENSORS | _PREARM
        health = _SENSORS | (_PREARM if s.prearm_ok else 0)
        b = s.battery
        return _Out(
            mavlink.MAVLink_sys_status_message,
            (
                present,
                present,
                health,
                min(max(int(self.load_permille), 0), 1000),
                min(int(b.voltage_v * 1000.0), 65534),
                min(int(b.current_a * 100.0), 32767),
                round(b.remaining * 100.0),
                0,
                min(c.malformed + c.truncated + c.bad_crc + c.unknown_message, 65535),
                min(c.unsigned_rejected + c.bad_signature, 65535),
                min(c.invalid_setpoint + c.unsupported_frame, 65535),
                min(c.wrong_target, 65535),
                min(c.handler_errors, 65535),
            ),
        )

    def _extended_sys_state(self, s: TelemetryView) -> Any:
        return _Out(
            mavlink.MAVLink_extended_sys_state_message,
            (mavlink.MAV_VTOL_STATE_UNDEFINED, int(s.landed_state)),
        )

    @staticmethod
    def _ms(s: TelemetryView) -> int:
        return int(s.time_boot_s * 1000.0) & 0xFFFFFFFF

    def _attitude(self, s: TelemetryView) -> Any:
        r, p, y = s.euler_rad
        w = s.rates_frd_rad_s
        return _Out(mavlink.MAVLink_attitude_message, (self._ms(s), r, p, y, w[0], w[1], w[2]))

    def _attitude_quaternion(self, s: TelemetryView) -> Any:
        q = s.q_wxyz
        w = s.rates_frd_rad_s
        return _Out(
            mavlink.MAVLink_attitude_quaternion_message,
            (self._ms(s), q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0]),
        )

    def _local_position_ned(self, s: TelemetryView) -> Any:
        p = s.position_ned_m
        v = s.velocity_ned_m_s
        return _Out(
            mavlink.MAVLink_local_position_ned_message,
            (self._ms(s), p[0], p[1], p[2], v[0], v[1], v[2]),
        )

    @staticmethod
    def _e7(deg: float) -> int:
        return round(deg * 1e7)

    def _global_position_int(self, s: TelemetryView) -> Any:
        g = s.global_position
        v = s.velocity_ned_m_s
        hdg = round(math.degrees(s.euler_rad[2]) * 100.0) % 36000
        return _Out(
            mavlink.MAVLink_global_position_int_message,
            (
                self._ms(s),
                self._e7(g.lat_deg),
                self._e7(g.lon_deg),
                round(g.alt_m * 1000.0),
                round(s.relative_alt_m * 1000.0),
                _clamp16(v[0] * 100.0),
                _clamp16(v[1] * 100.0),
                _clamp16(v[2] * 100.0),
                hdg,
            ),
        )

    def _gps_raw_int(self, s: TelemetryView) -> Any:
        g = s.global_position
        v = s.velocity_ned_m_s
        speed = math.hypot(v[0], v[1])
        cog = round(math.degrees(math.atan2(v[1], v[0])) * 100.0) % 36000 if speed > 0.1 else 65535
        alt_mm = round(g.alt_m * 1000.0)
        return _Out(
            mavlink.MAVLink_gps_raw_int_message,
            (
                int(s.time_boot_s * 1e6),
                mavlink.GPS_FIX_TYPE_3D_FIX,
                self._e7(g.lat_deg),
                self._e7(g.lon_deg),
                alt_mm,
                70,
                100,
                min(int(speed * 100.0), 65534),
                cog,
                12,
                alt_mm,
                300,
                500,
                150,
                0,
                0,
            ),
        )

    def _home_position(self, s: TelemetryView) -> Any:
        h = s.home
        x, y, z = s.home_ned_m
        return _Out(
            mavlink.MAVLink_home_position_message,
            (
                self._e7(h.lat_deg),
                self._e7(h.lon_deg),
                round(h.alt_m * 1000.0),
                x,
                y,
                z,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(s.time_boot_s * 1e6),
            ),
        )

    def _gps_global_origin(self, s: TelemetryView) -> Any:
        o = s.ekf_origin
        return _Out(
            mavlink.MAVLink_gps_global_origin_message,
            (
                self._e7(o.lat_deg),
                self._e7(o.lon_deg),
                round(o.alt_m * 1000.0),
                int(s.time_boot_s * 1e6),
            ),
        )

    def _battery_status(self, s: TelemetryView) -> Any:
        b = s.battery
        p = self.vehicle.params
        if b.remaining <= p["BAT_EMERGEN_THR"]:
            state = mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        elif b.remaining <= p["BAT_CRIT_THR"]:
            state = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif b.remaining <= p["BAT_LOW_THR"]:
            state = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            state = mavlink.MAV_BATTERY_CHARGE_STATE_OK
        voltages = [min(int(b.voltage_v * 1000.0), 65534)] + [65535] * 9
        t_rem = b.time_remaining_s
        return _Out(
            mavlink.MAVLink_battery_status_message,
            (
                0,
                mavlink.MAV_BATTERY_FUNCTION_ALL,
                mavlink.MAV_BATTERY_TYPE_LIPO,
                32767,
                voltages,
                min(int(b.current_a * 100.0), 32767),
                int(b.consumed_mah),
                -1,
                round(b.remaining * 100.0),
                int(min(t_rem, 2**31 - 1)) if math.isfinite(t_rem) else 0,
                state,
                [0, 0, 0, 0],
                0,
                0,
            ),
        )

    def _highres_imu(self, s: TelemetryView) -> Any:
        m = s.imu
        a, g, mg = m.accel_frd_m_s2, m.gyro_frd_rad_s, m.mag_frd_gauss
        return _Out(
            mavlink.MAVLink_highres_imu_message,
            (
                int(s.time_boot_s * 1e6),
                a[0],
                a[1],
                a[2],
                g[0],
                g[1],
                g[2],
                mg[0],
                mg[1],
                mg[2],
                m.abs_pressure_hpa,
                0.0,
                m.pressure_alt_m,
                m.temperature_c,
                0x1FFF,
                0,
            ),
        )

    def _system_time(self, s: TelemetryView) -> Any:
        return _Out(mavlink.MAVLink_system_time_message, (int(self._clock() * 1e6), self._ms(s)))

    def _timesync_request(self, s: TelemetryView) -> Any:
        return _Out(mavlink.MAVLink_timesync_message, (0, int(s.time_boot_s * 1e9)))

    def _attitude_target(self, s: TelemetryView) -> Any:
        q = s.attitude_sp_q_wxyz
        r = s.rates_sp_frd_rad_s
        return _Out(
            mavlink.MAVLink_attitude_target_message,
            (self._ms(s), 0, list(q), r[0], r[1], r[2], s.thrust_sp),
        )

    def _position_target(self, s: TelemetryView) -> Any:
        p, v, a = s.position_sp_ned_m, s.velocity_sp_ned_m_s, s.accel_sp_ned_m_s2
        mask = 0
        if not all(math.isfinite(c) for c in p):
            mask |= 0b111
        if not all(math.isfinite(c) for c in v):
            mask |= 0b111000
        if not all(math.isfinite(c) for c in a):
            mask |= 0b111000000
        mask |= 2048  # yaw rate not reported

        def z(x: float) -> float:
            return x if math.isfinite(x) else 0.0

        yaw = s.yaw_sp_rad
        return _Out(
            mavlink.MAVLink_position_target_local_ned_message,
            (
                self._ms(s),
                mavlink.MAV_FRAME_LOCAL_NED,
                mask,
                z(p[0]),
                z(p[1]),
                z(p[2]),
                z(v[0]),
                z(v[1]),
                z(v[2]),
                z(a[0]),
                z(a[1]),
                z(a[2]),
                yaw,
                0.0,
            ),
        )

    def _vfr_hud(self, s: TelemetryView) -> Any:
        v = s.velocity_ned_m_s
        w = s.wind_ned_m_s
        air = math.sqrt(sum((v[k] - w[k]) ** 2 for k in range(3)))
        hdg = round(math.degrees(s.euler_rad[2])) % 360
        return _Out(
            mavlink.MAVLink_vfr_hud_message,
            (
                air,
                math.hypot(v[0], v[1]),
                hdg,
                round(min(max(s.thrust_sp, 0.0), 1.0) * 100.0),
                s.global_position.alt_m,
                -v[2],
            ),
        )

    def _autopilot_version(self, s: TelemetryView) -> Any:
        uid = 0x7CF0_0000_0000_0000 | self.sysid
        return _Out(
            mavlink.MAVLink_autopilot_version_message,
            (
                CAPABILITIES,
                FLIGHT_SW_VERSION,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                uid,
                [0] * 18,
            ),
        )

    # ------------------------------------------------------------------ commands

    def _ack(self, link: _Link, addr: Address, msg: Any, command: int, result: MavResult) -> None:
        c = self._c
        c.commands += 1
        if result == MavResult.UNSUPPORTED:
            c.commands_unsupported += 1
        ack = mavlink.MAVLink_command_ack_message(
            command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send(link, ack, [addr])

    def _on_command_long(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=True):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        result = self._command(link, addr, msg, msg.command, p, frame=None)
        self._ack(link, addr, msg, msg.command, result)

    def _on_command_int(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=True):
            return
        x = msg.x / 1e7 if msg.x != 0x7FFFFFFF else _NAN
        y = msg.y / 1e7 if msg.y != 0x7FFFFFFF else _NAN
        p = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
        result = self._command(link, addr, msg, msg.command, p, frame=msg.frame)
        self._ack(link, addr, msg, msg.command, result)

    def _on_set_mode(self, link: _Link, addr: Address, msg: Any) -> None:
        if msg.target_system != self.sysid:
            self._c.wrong_target += 1
            return
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        result = self._set_mode(msg.base_mode, main, sub)
        self._ack(link, addr, msg, mavlink.MAV_CMD_DO_SET_MODE, result)

    def _set_mode(self, base_mode: int, main: int, sub: int) -> MavResult:
        v = self.vehicle
        if base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = FlightMode.from_main_sub(main, sub)
            if mode is not None:
                return v.set_mode(mode)
            if 1 <= main <= max(MainMode):
                # A PX4 mode that needs RC or a mission: refused, as PX4 does without them.
                return MavResult.TEMPORARILY_REJECTED
            return MavResult.UNSUPPORTED
        manual = base_mode & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if manual and base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED:
            return v.set_mode(FlightMode.POSCTL)
        if base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED or manual:
            return MavResult.TEMPORARILY_REJECTED
        return MavResult.UNSUPPORTED

    def _amsl(self, alt: float, frame: int | None) -> float:
        """An altitude parameter as AMSL (relative frames are above home)."""
        if frame in (
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        ):
            return alt + self.vehicle.home.alt_m
        return alt

    def _command(
        self,
        link: _Link,
        addr: Address,
        msg: Any,
        command: int,
        p: tuple[float, ...],
        frame: int | None,
    ) -> MavResult:
        v = self.vehicle
        m = mavlink
        if command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]):
                return MavResult.UNSUPPORTED
            action = round(p[0])
            force = math.isfinite(p[1]) and round(p[1]) == 21196
            if action == 1:
                return v.arm()
            if action == 0:
                return v.disarm(force=force)
            return MavResult.UNSUPPORTED
        if command == m.MAV_CMD_NAV_TAKEOFF:
            alt = p[6]
            if math.isfinite(alt):
                alt = self._amsl(alt, frame)
            elif not math.isnan(alt):
                return MavResult.DENIED
            yaw = math.radians(p[3]) if math.isfinite(p[3]) else None
            return v.takeoff(None if math.isnan(alt) else alt, yaw)
        if command == m.MAV_CMD_NAV_LAND:
            return v.land()
        if command == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return v.return_to_launch()
        if command == m.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:3]):
                return MavResult.DENIED
            return self._set_mode(int(p[0]) & 0xFF, int(p[1]) & 0xFF, int(p[2]) & 0xFF)
        if command == m.MAV_CMD_DO_REPOSITION:
            flags = int(p[1]) if math.isfinite(p[1]) else 0
            if not flags & 1 or flags & ~1:
                return MavResult.UNSUPPORTED
            here = v.telemetry_view().global_position
            lat = p[4] if math.isfinite(p[4]) else here.lat_deg
            lon = p[5] if math.isfinite(p[5]) else here.lon_deg
            alt = self._amsl(p[6], frame) if math.isfinite(p[6]) else here.alt_m
            if abs(lat) > 90.0 or abs(lon) > 180.0:
                return MavResult.DENIED
            yaw = math.radians(p[3]) if math.isfinite(p[3]) else None
            return v.reposition(Geodetic(lat, lon, alt), yaw)
        if command == m.MAV_CMD_DO_SET_HOME:
            if math.isfinite(p[0]) and p[0] > 0.5:
                return v.set_home(None)
            return v.set_home(Geodetic(p[4], p[5], self._amsl(p[6], frame)))
        if command == m.MAV_CMD_DO_FLIGHTTERMINATION:
            if math.isfinite(p[0]) and p[0] > 0.5:
                return v.terminate()
            return MavResult.DENIED
        if command == m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            return MavResult.ACCEPTED if p[0] == 0 else MavResult.DENIED
        if command == m.MAV_CMD_MISSION_START:
            return MavResult.DENIED
        if command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(link, p[0], p[1])
        if command == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            return self._send_message_interval(link, addr, p[0])
        if command == m.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(link, addr, p)
        if command == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p[0] == 1:
                self._send(link, self._autopilot_version(v.telemetry_view()), [addr])
                return MavResult.ACCEPTED
            return MavResult.DENIED
        return MavResult.UNSUPPORTED

    def _stream_name(self, msg_id: float) -> str | None:
        if not math.isfinite(msg_id):
            return None
        name = self._msg_ids.get(round(msg_id))
        return name if name in self._streamable else None

    def _set_message_interval(self, link: _Link, msg_id: float, interval_us: float) -> MavResult:
        name = self._stream_name(msg_id)
        if name is None or not math.isfinite(interval_us):
            return MavResult.FAILED
        if interval_us < 0:
            link.interval_s.pop(name, None)
        elif interval_us == 0:
            rate = link.default_rates_hz.get(name, 0.0)
            if rate > 0:
                link.interval_s[name] = 1.0 / rate
            else:
                link.interval_s.pop(name, None)
        else:
            link.interval_s[name] = interval_us * 1e-6
        link.next_due.pop(name, None)
        self._schedule_dirty = True
        return MavResult.ACCEPTED

    def _send_message_interval(self, link: _Link, addr: Address, msg_id: float) -> MavResult:
        name = self._stream_name(msg_id)
        if name is None:
            interval = 0
        elif name in link.interval_s:
            interval = round(link.interval_s[name] * 1e6)
        else:
            interval = -1
        mid = round(msg_id) if math.isfinite(msg_id) else 0
        self._send(link, mavlink.MAVLink_message_interval_message(mid & 0xFFFF, interval), [addr])
        return MavResult.ACCEPTED

    def _request_message(self, link: _Link, addr: Address, p: tuple[float, ...]) -> MavResult:
        if not math.isfinite(p[0]):
            return MavResult.DENIED
        msg_id = round(p[0])
        if msg_id == mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            return self._send_message_interval(link, addr, p[1])
        name = self._msg_ids.get(msg_id)
        if name is None:
            return MavResult.DENIED
        self._send(link, self._builders[name](self.vehicle.telemetry_view()), [addr])
        return MavResult.ACCEPTED

    # ------------------------------------------------------------------ setpoints

    def _on_position_target(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        c = self._c
        mask = msg.type_mask
        if mask & 512 and not mask & 0b111000000:
            c.invalid_setpoint += 1  # force setpoints are not implemented
            return
        pos = (msg.x, msg.y, msg.z)
        vel = (msg.vx, msg.vy, msg.vz)
        acc = (msg.afx, msg.afy, msg.afz)
        frame = msg.coordinate_frame
        if frame == mavlink.MAV_FRAME_BODY_NED:
            if not mask & 0b111:
                c.unsupported_frame += 1  # body-frame positions are not implemented
                return
            yaw = self.vehicle.telemetry_view().euler_rad[2]
            cy, sy = math.cos(yaw), math.sin(yaw)
            vel = (cy * vel[0] - sy * vel[1], sy * vel[0] + cy * vel[1], vel[2])
            acc = (cy * acc[0] - sy * acc[1], sy * acc[0] + cy * acc[1], acc[2])
        elif frame != mavlink.MAV_FRAME_LOCAL_NED:
            c.unsupported_frame += 1
            return
        sp = PositionTarget.from_fields(mask, pos, vel, acc, msg.yaw, msg.yaw_rate)
        if self.vehicle.submit_setpoint(sp) is not SetpointResult.ACCEPTED:
            c.invalid_setpoint += 1

    def _on_attitude_target(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        c = self._c
        mask = msg.type_mask
        if mask & AttitudeMask.THROTTLE_IGNORE or mask & AttitudeMask.THRUST_BODY_SET:
            c.invalid_setpoint += 1  # the thrust must be given as `thrust`
            return
        q = None if mask & AttitudeMask.ATTITUDE_IGNORE else tuple(float(x) for x in msg.q)
        rates = None
        if mask & AttitudeMask.RATES != AttitudeMask.RATES:
            raw = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
            rates = tuple(0.0 if mask & (1 << k) else float(raw[k]) for k in range(3))
        sp = AttitudeTarget(thrust=float(msg.thrust), q_wxyz=q, body_rates_rad_s=rates)  # type: ignore[arg-type]
        if self.vehicle.submit_setpoint(sp) is not SetpointResult.ACCEPTED:
            c.invalid_setpoint += 1

    # ------------------------------------------------------------------ parameters

    def _param_value(self, index: int) -> Any:
        params = self.vehicle.params
        name = params.name_at(index)
        spec = params.spec(name)
        value = params[name]
        if spec.kind == "int":
            encoded = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            ptype = mavlink.MAV_PARAM_TYPE_INT32
        else:
            encoded = value
            ptype = mavlink.MAV_PARAM_TYPE_REAL32
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), encoded, ptype, len(params), index
        )

    def _on_param_request_list(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        self._param_queue.extend((link, addr, k) for k in range(len(self.vehicle.params)))

    def _send_param_queue(self) -> None:
        q = self._param_queue
        if not q:
            return
        batch, self._param_queue = q[:25], q[25:]
        for link, addr, k in batch:
            self._send(link, self._param_value(k), [addr])

    @staticmethod
    def _param_id(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return str(raw).rstrip("\x00")

    def _on_param_request_read(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        params = self.vehicle.params
        if msg.param_index >= 0:
            if msg.param_index >= len(params):
                self._c.params_rejected += 1
                return
            index = msg.param_index
        else:
            name = self._param_id(msg.param_id)
            if name not in params:
                self._c.params_rejected += 1
                return
            index = params.index_of(name)
        self._send(link, self._param_value(index), [addr])

    def _on_param_set(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        params = self.vehicle.params
        name = self._param_id(msg.param_id)
        if name not in params:
            self._c.params_rejected += 1
            return
        if params.spec(name).kind == "int":
            value: float = struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
        else:
            value = msg.param_value
        result = self.vehicle.set_param(name, value)
        index = params.index_of(name)
        if result is ParamSetResult.OK:
            for lk in self.links:
                self._send(lk, self._param_value(index))
        else:
            self._c.params_rejected += 1
            self._send(link, self._param_value(index), [addr])

    # ------------------------------------------------------------------ missions, time

    def _on_mission_request_list(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        reply = mavlink.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
        )
        self._send(link, reply, [addr])

    def _mission_ack(self, link: _Link, addr: Address, msg: Any, result: int) -> None:
        reply = mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type
        )
        self._send(link, reply, [addr])

    def _on_mission_count(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        result = mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_NO_SPACE
        self._mission_ack(link, addr, msg, result)

    def _on_mission_clear_all(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        self._mission_ack(link, addr, msg, mavlink.MAV_MISSION_ACCEPTED)

    def _on_mission_request_item(self, link: _Link, addr: Address, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component, broadcast=False):
            return
        self._mission_ack(link, addr, msg, mavlink.MAV_MISSION_INVALID_SEQUENCE)

    def _on_timesync(self, link: _Link, addr: Address, msg: Any) -> None:
        if msg.tc1 != 0:
            return  # a reply to our own request
        now_ns = int(self.vehicle.time_s * 1e9)
        self._send(link, mavlink.MAVLink_timesync_message(now_ns, msg.ts1), [addr])

    def _on_ping(self, link: _Link, addr: Address, msg: Any) -> None:
        if msg.target_system != 0:
            return  # a response to someone's ping
        reply = mavlink.MAVLink_ping_message(
            msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send(link, reply, [addr])


def _clamp16(v: float) -> int:
    return max(-32768, min(32767, round(v)))
