"""The tcpf wire protocol: binary message encoding, key layout and the replay rule.

Pure: no Zenoh import, no I/O. :mod:`tcpf_core.transport.zenoh_transport` carries these bytes over
Zenoh;
``docs/protocol.md`` is the normative description (byte tables, rules); this module is its
implementation and the two must agree.

Every payload is a 32-byte :class:`Header` followed by one body. The bodies are the frozen
dataclasses :class:`Coord`, :class:`Telemetry`, :class:`MavlinkFrame`, :class:`Command`,
:class:`Reply`, :class:`Event` and :class:`Pace`. :func:`encode` packs ``(header, body)``;
:func:`decode` unpacks a payload into an :class:`Envelope` or raises exactly one
:class:`WireError` subclass saying what is wrong. All integers are little-endian; floats are
IEEE 754 binary64 (binary32 for the battery percentage). The layouts are fixed per protocol
version: a payload of the wrong length is an error, never silently padded or truncated.

Senders are identified by a 16-bit id: vehicles ``1..255`` (their MAVLink system id),
ground stations ``256..65535``. Each sender process has an *epoch* (its start time, UTC ns) and
one sequence counter per message type; :class:`ReplayGuard` implements the acceptance rule
(newer epoch: accept and restart; same epoch: sequence must increase; older epoch: reject).

Keys follow ``tcpf/<fleet>/<segment>/<topic>`` where ``<segment>`` is a vehicle id in decimal
or ``mission`` (mission-wide keys, sent by ground stations); :func:`data_key`,
:func:`parse_data_key` and :func:`route_problem` implement the layout and who may send what.
"""

from __future__ import annotations

import enum
import math
import re
import struct
import zlib
from dataclasses import dataclass
from typing import ClassVar, Final

__all__ = [
    "GROUND_STATION_IDS",
    "HEADER_SIZE",
    "KEY_ROOT",
    "MAGIC",
    "MAX_MAVLINK_BYTES",
    "MAX_PACE_KNOTS",
    "MAX_TEXT_BYTES",
    "MISSION_SEGMENT",
    "OPERATOR_CODES",
    "PROTOCOL_VERSION",
    "SUPPORTED_VERSIONS",
    "VEHICLE_IDS",
    "AgentPhase",
    "BadFieldError",
    "BadMagicError",
    "Body",
    "Command",
    "CommandCode",
    "Coord",
    "Direction",
    "DropReason",
    "Envelope",
    "Event",
    "EventLevel",
    "Header",
    "LandedState",
    "Latch",
    "LinkCounters",
    "LinkState",
    "MavlinkFrame",
    "MsgType",
    "Pace",
    "ReplayGuard",
    "Reply",
    "ReplyStatus",
    "Telemetry",
    "TrailingBytesError",
    "TruncatedError",
    "UnknownTypeError",
    "UnsupportedVersionError",
    "WireError",
    "alive_key",
    "check_fleet_name",
    "command_key",
    "data_key",
    "decode",
    "encode",
    "fleet_prefix",
    "fleet_tag",
    "is_ground_station_id",
    "is_vehicle_id",
    "parse_alive_key",
    "parse_data_key",
    "route_problem",
]

MAGIC: Final = b"TF"
"""First two bytes of every payload (ASCII ``TF``)."""
PROTOCOL_VERSION: Final = 1
"""Version written by this implementation (byte 2 of every payload)."""
SUPPORTED_VERSIONS: Final = frozenset({1})
"""Versions this implementation decodes; others raise :class:`UnsupportedVersionError`."""
HEADER_SIZE: Final = 32
"""Size of the common header in bytes (version 1)."""
MAX_TEXT_BYTES: Final = 4000
"""Longest UTF-8 text (bytes) of a :class:`Reply` message or an :class:`Event`."""
MAX_MAVLINK_BYTES: Final = 8192
"""Longest raw MAVLink data of one :class:`MavlinkFrame` (bytes)."""
MAX_PACE_KNOTS: Final = 255
"""Most knots of one :class:`Pace` profile."""
VEHICLE_IDS: Final = range(1, 256)
"""Sender ids of vehicles (= MAVLink system id)."""
GROUND_STATION_IDS: Final = range(256, 65536)
"""Sender ids of ground stations (GCS processes, MAVLink bridges)."""
KEY_ROOT: Final = "tcpf"
"""First segment of every tcpf key expression."""
MISSION_SEGMENT: Final = "mission"
"""Sender segment of mission-wide keys (``tcpf/<fleet>/mission/<topic>``)."""

_U32 = 0xFFFF_FFFF
_isfinite = math.isfinite
_INF = math.inf
_U64 = 0xFFFF_FFFF_FFFF_FFFF
_I64_MAX = 0x7FFF_FFFF_FFFF_FFFF


# --------------------------------------------------------------------------------------------
# Errors


class WireError(ValueError):
    """A payload (or a message being built) does not follow the tcpf wire protocol."""


class TruncatedError(WireError):
    """The payload ends before the header or the body is complete."""


class TrailingBytesError(WireError):
    """The payload is longer than its header and body."""


class BadMagicError(WireError):
    """The payload does not start with :data:`MAGIC`: it is not a tcpf message."""


class UnsupportedVersionError(WireError):
    """The payload's protocol version is not in :data:`SUPPORTED_VERSIONS`."""

    def __init__(self, version: int) -> None:
        self.version = version
        super().__init__(
            f"protocol version {version} is not supported "
            f"(this implementation decodes {sorted(SUPPORTED_VERSIONS)})"
        )


class UnknownTypeError(WireError):
    """The header's message type is not one of :class:`MsgType`."""

    def __init__(self, type_code: int) -> None:
        self.type_code = type_code
        super().__init__(
            f"unknown message type {type_code} (known: "
            + ", ".join(f"{t.value}={t.name}" for t in MsgType)
            + ")"
        )


class BadFieldError(WireError):
    """A field has a value the protocol does not allow (out of range, non-finite, bad UTF-8).

    Parameters
    ----------
    field
        ``Message.field`` name of the offending field.
    problem
        What was expected and what was found.
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")


# --------------------------------------------------------------------------------------------
# Enumerations


class MsgType(enum.IntEnum):
    """Message type (byte 3 of the header)."""

    COORD = 1
    TELEMETRY = 2
    MAVLINK = 3
    COMMAND = 4
    REPLY = 5
    EVENT = 6
    PACE = 7
    LATCH = 8


class LinkState(enum.IntEnum):
    """State of an agent's MAVLink link to its vehicle."""

    NONE = 0
    """No heartbeat received yet."""
    OK = 1
    """Heartbeats arrive."""
    LOST = 2
    """Heartbeats stopped after the link was up."""


class AgentPhase(enum.IntEnum):
    """What a coordination agent is doing (``tcpf_gcs.agent.agent.Phase``)."""

    IDLE = 0
    """Not flying the mission: on the ground, or the autopilot flies by itself (takeoff)."""
    PREPARING = 1
    """Streaming the start point and flying there in OFFBOARD."""
    READY = 2
    """Holding at the start point, waiting for mission time 0."""
    RUNNING = 3
    """Coordinated path following."""
    ARRIVED = 4
    """γ reached t_f: holding the end point, still sharing γ."""
    HANDED_OVER = 5
    """The autopilot flies (HOLD, LAND or RTL was commanded, or someone took over)."""


class LandedState(enum.IntEnum):
    """MAVLink ``MAV_LANDED_STATE`` (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Direction(enum.IntEnum):
    """Direction of a forwarded MAVLink frame."""

    UP = 1
    """Ground to vehicle (uplink): sent by a ground station on ``<vehicle>/mavlink/up``."""
    DOWN = 2
    """Vehicle to ground (downlink): sent by the vehicle's agent on ``<vehicle>/mavlink/down``."""


class CommandCode(enum.IntEnum):
    """Commands a ground station sends to an agent (arguments in :class:`Command`)."""

    ARM = 1
    DISARM = 2
    TAKEOFF = 3
    """Argument ``alt_m``: take off to this height above home (m, > 0)."""
    PREPARE = 4
    """Fly to the mission start point and hold there."""
    START = 5
    """Argument ``t0_utc_ns``: the UTC instant (ns since 1970) that is mission time 0."""
    PACE = 6
    """Arguments ``rate`` (desired γ̇, > 0) and ``at_mission_time_s`` (when it takes effect)."""
    HOLD = 7
    LAND = 8
    RTL = 9
    ABORT = 10
    RELEASE = 11
    """Clear the fleet's operator latch (:class:`Latch`): the vehicle must be on the ground."""


OPERATOR_CODES: Final = frozenset(
    {CommandCode.HOLD, CommandCode.LAND, CommandCode.RTL, CommandCode.ABORT}
)
"""The operator's commands: each sets the fleet's operator latch (:class:`Latch`)."""


class ReplyStatus(enum.IntEnum):
    """Outcome of a command."""

    OK = 0
    """Done (or accepted, for commands that complete later, such as START)."""
    REJECTED = 1
    """Refused in the current state (e.g. TAKEOFF while disarmed); nothing was done."""
    FAILED = 2
    """Tried and failed (the vehicle refused, or the handler raised)."""
    TIMEOUT = 3
    """No answer in time (made by the ground station, never sent by an agent)."""
    UNKNOWN_VEHICLE = 4
    """No such vehicle is alive (made by the ground station, never sent by an agent)."""
    BAD_REQUEST = 5
    """The request could not be decoded or failed validation (fleet, sender, replay)."""


class EventLevel(enum.IntEnum):
    """Severity of an :class:`Event` (the values of Python's :mod:`logging` levels)."""

    DEBUG = 10
    INFO = 20
    WARNING = 30
    ERROR = 40
    CRITICAL = 50


class DropReason(enum.Enum):
    """Why a received sample was not delivered (one counter each in the transport)."""

    MALFORMED = "malformed"
    """Not decodable: truncated, trailing bytes, bad magic or a bad field value."""
    WRONG_VERSION = "wrong_version"
    """A protocol version this implementation does not decode."""
    UNKNOWN_TYPE = "unknown_type"
    """A message type this implementation does not know."""
    WRONG_FLEET = "wrong_fleet"
    """The header's fleet tag is not this fleet's."""
    SPOOFED_SENDER = "spoofed_sender"
    """The header's sender may not send on this key (id differs from the key's segment)."""
    REPLAYED = "replayed"
    """Duplicate, reordered or replayed: sequence not newer, or an older epoch."""
    FOREIGN_KEY = "foreign_key"
    """A key outside the protocol's layout, or a message type that does not belong on it."""


# --------------------------------------------------------------------------------------------
# Sender ids, fleet names and tags


def is_vehicle_id(sender_id: int) -> bool:
    """True if ``sender_id`` is a vehicle id (1..255)."""
    return 1 <= sender_id <= 255


def is_ground_station_id(sender_id: int) -> bool:
    """True if ``sender_id`` is a ground-station id (256..65535)."""
    return 256 <= sender_id <= 65535


_FLEET_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def check_fleet_name(fleet: str) -> str:
    """Return ``fleet`` if it is a valid fleet name, else raise :class:`ValueError`.

    A fleet name is one key segment: 1 to 64 characters from ``A-Z a-z 0-9 _ . -``, starting
    with a letter or digit (so it never contains Zenoh's ``/ * $ ? #`` specials).
    """
    if not isinstance(fleet, str) or _FLEET_RE.fullmatch(fleet) is None:
        raise ValueError(
            f"fleet name must be 1-64 characters of [A-Za-z0-9_.-] starting with a letter or "
            f"digit, got {fleet!r}"
        )
    return fleet


def fleet_tag(fleet: str) -> int:
    """The header's fleet tag: CRC-32 (zlib, ISO-HDLC) of the UTF-8 fleet name."""
    return zlib.crc32(check_fleet_name(fleet).encode()) & _U32


# --------------------------------------------------------------------------------------------
# Field checks (shared by construction and decoding)


def _finite(cls: str, name: str, value: float) -> None:
    if not math.isfinite(value):
        raise BadFieldError(f"{cls}.{name}", f"must be finite, got {value!r}")


def _finite_or_nan(cls: str, name: str, value: float) -> None:
    if math.isinf(value):
        raise BadFieldError(f"{cls}.{name}", f"must be finite or NaN (unknown), got {value!r}")


def _int_range(cls: str, name: str, value: int, lo: int, hi: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise BadFieldError(f"{cls}.{name}", f"must be an integer in {lo}..{hi}, got {value!r}")


def _enum(cls: str, name: str, enum_type: type[enum.IntEnum], value: int) -> enum.IntEnum:
    try:
        return enum_type(value)
    except ValueError:
        allowed = ", ".join(f"{m.value}={m.name}" for m in enum_type)
        raise BadFieldError(f"{cls}.{name}", f"must be one of {allowed}, got {value!r}") from None


def _text(cls: str, name: str, value: str) -> bytes:
    if not isinstance(value, str):
        raise BadFieldError(f"{cls}.{name}", f"must be a str, got {type(value).__name__}")
    try:
        raw = value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise BadFieldError(f"{cls}.{name}", f"is not encodable as UTF-8 ({exc})") from None
    if len(raw) > MAX_TEXT_BYTES:
        raise BadFieldError(
            f"{cls}.{name}", f"must be at most {MAX_TEXT_BYTES} UTF-8 bytes, got {len(raw)}"
        )
    return raw


def _decode_text(cls: str, name: str, raw: bytes) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BadFieldError(f"{cls}.{name}", f"is not valid UTF-8 ({exc})") from None


# --------------------------------------------------------------------------------------------
# Header and bodies


@dataclass(frozen=True, slots=True)
class Header:
    """The common header of every message (the magic, version and type are implied).

    Parameters
    ----------
    fleet_tag
        :func:`fleet_tag` of the sender's fleet.
    sender_id
        Vehicle (1..255) or ground station (256..65535) that sent the message.
    epoch
        The sender process's epoch: its start time, UTC ns since 1970 (``0..2**64-1``). A new
        process of the same sender must use a larger epoch (see :class:`ReplayGuard`).
    seq
        Sequence number of this message in the sender's stream of this message type
        (``0..2**32-1``), +1 per message.
    mission_time_s
        The sender's mission time when it sent the message (s); NaN before the mission starts.
    """

    fleet_tag: int
    sender_id: int
    epoch: int
    seq: int
    mission_time_s: float

    def __post_init__(self) -> None:
        # One fast expression on the hot path; the slow path names the offending field.
        if not (
            type(self.fleet_tag) is int
            and type(self.sender_id) is int
            and type(self.epoch) is int
            and type(self.seq) is int
            and 0 <= self.fleet_tag <= _U32
            and 1 <= self.sender_id <= 65535
            and 0 <= self.epoch <= _U64
            and 0 <= self.seq <= _U32
            and abs(self.mission_time_s) != _INF  # NaN passes: unknown mission time
        ):
            _int_range("Header", "fleet_tag", self.fleet_tag, 0, _U32)
            _int_range("Header", "sender_id", self.sender_id, 1, 65535)
            _int_range("Header", "epoch", self.epoch, 0, _U64)
            _int_range("Header", "seq", self.seq, 0, _U32)
            _finite_or_nan("Header", "mission_time_s", self.mission_time_s)


@dataclass(frozen=True, slots=True)
class Coord:
    """The coordination state a vehicle shares with its neighbours (≥ 100 Hz).

    Parameters
    ----------
    gamma
        Virtual time γ (s, finite).
    gamma_dot
        Its rate γ̇ (dimensionless, finite).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.COORD

    gamma: float
    gamma_dot: float

    def __post_init__(self) -> None:
        if not (_isfinite(self.gamma) and _isfinite(self.gamma_dot)):
            _finite("Coord", "gamma", self.gamma)
            _finite("Coord", "gamma_dot", self.gamma_dot)


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """Receive statistics of one incoming coordination link (neighbour → this vehicle).

    All counters are cumulative since the agent started and wrap at 2**32.

    Parameters
    ----------
    neighbour_id
        The sending vehicle (1..255).
    received
        γ samples from that neighbour accepted by the transport.
    dropped_by_schedule
        Of those, dropped because the link schedule had the edge inactive at arrival.
    dropped_by_loss
        Of those, dropped by the configured random loss.
    stale
        Of those, discarded as too old when they were due to be used.
    """

    neighbour_id: int
    received: int
    dropped_by_schedule: int
    dropped_by_loss: int
    stale: int

    def __post_init__(self) -> None:
        _int_range("LinkCounters", "neighbour_id", self.neighbour_id, 1, 255)
        for name in ("received", "dropped_by_schedule", "dropped_by_loss", "stale"):
            _int_range("LinkCounters", name, getattr(self, name), 0, _U32)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """The state of one vehicle and its agent, for the ground station (≥ 10 Hz).

    Floats may be NaN for "unknown" (never ±inf).

    Parameters
    ----------
    link_state
        The agent's MAVLink link to its vehicle.
    custom_mode
        PX4 ``custom_mode`` of the last HEARTBEAT (main mode in bits 16-23, sub mode 24-31).
    armed
        Armed flag of the last HEARTBEAT.
    landed_state
        From EXTENDED_SYS_STATE.
    battery_pct
        Remaining battery, 0..100 % (binary32 on the wire), NaN if unknown.
    position_enu_m
        Position (east, north, up) in the scenario's ENU frame (m).
    velocity_enu_m_s
        Velocity (east, north, up) in the scenario's ENU frame (m/s).
    gamma, gamma_dot
        The vehicle's virtual time γ (s) and its rate γ̇.
    e_pf_m
        Path-following error norm ‖e_PF‖ (m).
    alpha_bar
        The coupling term ᾱ of the coordination law.
    neighbours_used
        Ids of the neighbours whose γ was used in the last second (strictly increasing).
    links
        Per-neighbour link counters (strictly increasing ``neighbour_id``).
    phase
        The agent's :class:`AgentPhase`.
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.TELEMETRY

    link_state: LinkState
    custom_mode: int
    armed: bool
    landed_state: LandedState
    battery_pct: float
    position_enu_m: tuple[float, float, float]
    velocity_enu_m_s: tuple[float, float, float]
    gamma: float
    gamma_dot: float
    e_pf_m: float
    alpha_bar: float
    neighbours_used: tuple[int, ...] = ()
    links: tuple[LinkCounters, ...] = ()
    phase: AgentPhase = AgentPhase.IDLE
    latch: int = 0
    """The operator latch as this agent holds it: the :class:`CommandCode` of the operator
    command that set it (HOLD, LAND, RTL, ABORT), 0 when none is set (:class:`Latch`)."""

    def __post_init__(self) -> None:
        c = "Telemetry"
        object.__setattr__(self, "phase", _enum(c, "phase", AgentPhase, self.phase))
        if self.latch != 0 and self.latch not in OPERATOR_CODES:
            raise BadFieldError(
                f"{c}.latch", f"must be 0 or an operator command code, got {self.latch!r}"
            )
        object.__setattr__(self, "link_state", _enum(c, "link_state", LinkState, self.link_state))
        object.__setattr__(
            self, "landed_state", _enum(c, "landed_state", LandedState, self.landed_state)
        )
        if not isinstance(self.armed, bool):
            raise BadFieldError(f"{c}.armed", f"must be a bool, got {self.armed!r}")
        _int_range(c, "custom_mode", self.custom_mode, 0, _U32)
        if not (math.isnan(self.battery_pct) or 0.0 <= self.battery_pct <= 100.0):
            raise BadFieldError(
                f"{c}.battery_pct", f"must be in 0..100 or NaN, got {self.battery_pct!r}"
            )
        for name in ("position_enu_m", "velocity_enu_m_s"):
            vec = getattr(self, name)
            if not isinstance(vec, tuple) or len(vec) != 3:
                raise BadFieldError(f"{c}.{name}", f"must be a tuple of 3 floats, got {vec!r}")
            for v in vec:
                _finite_or_nan(c, name, v)
        for name in ("gamma", "gamma_dot", "e_pf_m", "alpha_bar"):
            _finite_or_nan(c, name, getattr(self, name))
        if not isinstance(self.neighbours_used, tuple) or len(self.neighbours_used) > 255:
            raise BadFieldError(f"{c}.neighbours_used", "must be a tuple of at most 255 ids")
        prev = 0
        for n in self.neighbours_used:
            _int_range(c, "neighbours_used[]", n, 1, 255)
            if n <= prev:
                raise BadFieldError(
                    f"{c}.neighbours_used",
                    f"must be strictly increasing, got {self.neighbours_used!r}",
                )
            prev = n
        if not isinstance(self.links, tuple) or len(self.links) > 255:
            raise BadFieldError(f"{c}.links", "must be a tuple of at most 255 LinkCounters")
        prev = 0
        for link in self.links:
            if not isinstance(link, LinkCounters):
                raise BadFieldError(f"{c}.links", f"items must be LinkCounters, got {link!r}")
            if link.neighbour_id <= prev:
                raise BadFieldError(f"{c}.links", "neighbour ids must be strictly increasing")
            prev = link.neighbour_id


@dataclass(frozen=True, slots=True)
class MavlinkFrame:
    """Raw MAVLink bytes forwarded between a vehicle and ground stations.

    Parameters
    ----------
    vehicle_id
        The vehicle the bytes come from (DOWN) or are for (UP), 1..255.
    direction
        :class:`Direction`.
    data
        One or more complete MAVLink v1/v2 frames as they travelled in one UDP datagram
        (1..:data:`MAX_MAVLINK_BYTES` bytes; not parsed by the transport).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.MAVLINK

    vehicle_id: int
    direction: Direction
    data: bytes

    def __post_init__(self) -> None:
        _int_range("MavlinkFrame", "vehicle_id", self.vehicle_id, 1, 255)
        object.__setattr__(
            self, "direction", _enum("MavlinkFrame", "direction", Direction, self.direction)
        )
        if not isinstance(self.data, bytes) or not 1 <= len(self.data) <= MAX_MAVLINK_BYTES:
            raise BadFieldError(
                "MavlinkFrame.data", f"must be 1..{MAX_MAVLINK_BYTES} bytes, got {len(self.data)}"
            )


# Arguments each command code requires; the others must be None.
_COMMAND_ARGS: Final[dict[CommandCode, tuple[str, ...]]] = {
    CommandCode.ARM: (),
    CommandCode.DISARM: (),
    CommandCode.TAKEOFF: ("alt_m",),
    CommandCode.PREPARE: (),
    CommandCode.START: ("t0_utc_ns",),
    CommandCode.PACE: ("rate", "at_mission_time_s"),
    CommandCode.HOLD: (),
    CommandCode.LAND: (),
    CommandCode.RTL: (),
    CommandCode.ABORT: (),
    CommandCode.RELEASE: (),
}
_ALL_COMMAND_ARGS: Final = ("alt_m", "t0_utc_ns", "rate", "at_mission_time_s")


@dataclass(frozen=True, slots=True)
class Command:
    """A command from a ground station to one vehicle's agent (sent as a Zenoh query).

    The vehicle is the one whose key the query is sent to (``tcpf/<fleet>/<id>/cmd``); exactly
    the arguments of ``code`` are set, the others are None. Build with the class methods
    (``Command.takeoff(10.0)``) rather than by hand.

    Parameters
    ----------
    code
        :class:`CommandCode`.
    alt_m
        TAKEOFF height above home (m, finite, > 0).
    t0_utc_ns
        START: UTC instant of mission time 0 (ns since 1970, 1..2**63-1).
    rate
        PACE: the desired rate of virtual time γ̇_d from ``at_mission_time_s`` on (finite, > 0).
    at_mission_time_s
        PACE: mission time at which ``rate`` takes effect (s, finite).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.COMMAND

    code: CommandCode
    alt_m: float | None = None
    t0_utc_ns: int | None = None
    rate: float | None = None
    at_mission_time_s: float | None = None

    def __post_init__(self) -> None:
        code = _enum("Command", "code", CommandCode, self.code)
        object.__setattr__(self, "code", code)
        wanted = _COMMAND_ARGS[code]
        for name in _ALL_COMMAND_ARGS:
            value = getattr(self, name)
            if name in wanted and value is None:
                raise BadFieldError(f"Command.{name}", f"is required by {code.name}")
            if name not in wanted and value is not None:
                raise BadFieldError(f"Command.{name}", f"is not an argument of {code.name}")
        if code is CommandCode.TAKEOFF:
            _finite("Command", "alt_m", self.alt_m)
            if not self.alt_m > 0.0:
                raise BadFieldError("Command.alt_m", f"must be > 0 m, got {self.alt_m!r}")
        elif code is CommandCode.START:
            _int_range("Command", "t0_utc_ns", self.t0_utc_ns, 1, _I64_MAX)
        elif code is CommandCode.PACE:
            _finite("Command", "rate", self.rate)
            if not self.rate > 0.0:
                raise BadFieldError("Command.rate", f"must be > 0, got {self.rate!r}")
            _finite("Command", "at_mission_time_s", self.at_mission_time_s)

    @classmethod
    def arm(cls) -> Command:
        """ARM."""
        return cls(CommandCode.ARM)

    @classmethod
    def disarm(cls) -> Command:
        """DISARM."""
        return cls(CommandCode.DISARM)

    @classmethod
    def takeoff(cls, alt_m: float) -> Command:
        """TAKEOFF to ``alt_m`` metres above home."""
        return cls(CommandCode.TAKEOFF, alt_m=float(alt_m))

    @classmethod
    def prepare(cls) -> Command:
        """PREPARE: fly to the mission start point and hold."""
        return cls(CommandCode.PREPARE)

    @classmethod
    def start(cls, t0_utc_ns: int) -> Command:
        """START the mission; mission time 0 is the UTC instant ``t0_utc_ns`` (ns)."""
        return cls(CommandCode.START, t0_utc_ns=int(t0_utc_ns))

    @classmethod
    def pace(cls, rate: float, at_mission_time_s: float) -> Command:
        """PACE: desired γ̇ = ``rate`` from mission time ``at_mission_time_s`` on."""
        return cls(CommandCode.PACE, rate=float(rate), at_mission_time_s=float(at_mission_time_s))

    @classmethod
    def hold(cls) -> Command:
        """HOLD position."""
        return cls(CommandCode.HOLD)

    @classmethod
    def land(cls) -> Command:
        """LAND where the vehicle is."""
        return cls(CommandCode.LAND)

    @classmethod
    def rtl(cls) -> Command:
        """Return to launch."""
        return cls(CommandCode.RTL)

    @classmethod
    def abort(cls) -> Command:
        """ABORT the mission (the agent's abort procedure)."""
        return cls(CommandCode.ABORT)

    @classmethod
    def release(cls) -> Command:
        """RELEASE the operator latch (the vehicle must be on the ground)."""
        return cls(CommandCode.RELEASE)

    def describe(self) -> str:
        """Human-readable form, e.g. ``TAKEOFF(alt_m=10.0)``."""
        args = ", ".join(f"{n}={getattr(self, n)!r}" for n in _COMMAND_ARGS[self.code])
        return f"{self.code.name}({args})" if args else self.code.name


@dataclass(frozen=True, slots=True)
class Reply:
    """The answer to a :class:`Command`.

    Parameters
    ----------
    status
        :class:`ReplyStatus`.
    code
        The command answered, None if the request could not be decoded.
    message
        Human-readable explanation naming the vehicle (≤ :data:`MAX_TEXT_BYTES` UTF-8 bytes).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.REPLY

    status: ReplyStatus
    code: CommandCode | None
    message: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", _enum("Reply", "status", ReplyStatus, self.status))
        if self.code is not None:
            object.__setattr__(self, "code", _enum("Reply", "code", CommandCode, self.code))
        _text("Reply", "message", self.message)

    @property
    def ok(self) -> bool:
        """True if ``status`` is OK."""
        return self.status is ReplyStatus.OK


@dataclass(frozen=True, slots=True)
class Event:
    """A log-worthy event of an agent or a ground station (mode changes, warnings, failures).

    Parameters
    ----------
    level
        :class:`EventLevel`.
    text
        The event (≤ :data:`MAX_TEXT_BYTES` UTF-8 bytes).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.EVENT

    level: EventLevel
    text: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "level", _enum("Event", "level", EventLevel, self.level))
        _text("Event", "text", self.text)


@dataclass(frozen=True, slots=True)
class Pace:
    """The γ̇_d profile an agent flies, as the GCS's PACE commands made it (≈ 1 Hz).

    The knots are those of :class:`tcpf_core.coordination.PaceProfile`: γ̇_d is piecewise
    linear through ``(knots_t_s[k], knots_rate[k])`` and constant after the last knot; a
    repeated time is a step. A restarted agent takes up the newest profile its peers fly
    (:meth:`newer_than`); ``docs/agent.md``.

    Parameters
    ----------
    knots_t_s
        Knot times, mission time, s: 1..:data:`MAX_PACE_KNOTS` finite values, non-decreasing,
        the first 0.
    knots_rate
        γ̇_d at each knot (finite, > 0), as many as ``knots_t_s``.
    changes
        How many GCS pace changes this profile embodies (``0..2**32-1``; 0: the scenario's own).
    changed_utc_ns
        When the latest of those changes was accepted, UTC ns since 1970 (by the agent that
        accepted it, ``1..2**63-1``); 0 if and only if ``changes`` is 0.
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.PACE

    knots_t_s: tuple[float, ...]
    knots_rate: tuple[float, ...]
    changes: int = 0
    changed_utc_ns: int = 0

    def __post_init__(self) -> None:
        c = "Pace"
        ts, rs = self.knots_t_s, self.knots_rate
        if not isinstance(ts, tuple) or not 1 <= len(ts) <= MAX_PACE_KNOTS:
            raise BadFieldError(
                f"{c}.knots_t_s", f"must be a tuple of 1..{MAX_PACE_KNOTS} times, got {ts!r}"
            )
        if not isinstance(rs, tuple) or len(rs) != len(ts):
            raise BadFieldError(
                f"{c}.knots_rate", f"must be a tuple of {len(ts)} rates (one per knot)"
            )
        prev = 0.0
        for t in ts:
            _finite(c, "knots_t_s", t)
            if t < prev:
                raise BadFieldError(f"{c}.knots_t_s", f"must be non-decreasing, got {ts!r}")
            prev = t
        if ts[0] != 0.0:
            raise BadFieldError(f"{c}.knots_t_s", f"the first knot must be at 0 s, got {ts[0]!r}")
        for r in rs:
            _finite(c, "knots_rate", r)
            if not r > 0.0:
                raise BadFieldError(f"{c}.knots_rate", f"must be > 0, got {r!r}")
        _int_range(c, "changes", self.changes, 0, _U32)
        _int_range(c, "changed_utc_ns", self.changed_utc_ns, 0, _I64_MAX)
        if (self.changes == 0) != (self.changed_utc_ns == 0):
            raise BadFieldError(
                f"{c}.changed_utc_ns",
                f"must be 0 exactly when changes is 0, got {self.changed_utc_ns} with "
                f"{self.changes} changes",
            )

    @property
    def revision(self) -> tuple[int, int]:
        """``(changed_utc_ns, changes)``: the larger revision is the newer profile."""
        return (self.changed_utc_ns, self.changes)

    def newer_than(self, other: Pace) -> bool:
        """True if this profile comes from a later pace change than ``other``'s."""
        return self.revision > other.revision


@dataclass(frozen=True, slots=True)
class Latch:
    """The fleet's operator latch as an agent holds it (on change and ≈ 1 Hz).

    An operator's HOLD, LAND, RTL or ABORT, from any ground station to any vehicle, sets it;
    every agent takes up the newest latch its peers publish, so it is fleet-wide. While it is
    set no automation arms, takes off, engages OFFBOARD/GUIDED or starts a mission: agents
    refuse ARM, TAKEOFF, PREPARE, START and PACE and never re-engage OFFBOARD by themselves.
    Only an explicit RELEASE clears it (``tcpf-gcs release``, or ``mission run`` once every
    vehicle is on the ground). ``docs/agent.md`` § Operator latch.

    Parameters
    ----------
    code
        The operator command that set it (one of :data:`OPERATOR_CODES`), or ``RELEASE``:
        cleared.
    by
        Who did: the ground station's sender id (256..65535).
    vehicle_id
        The vehicle the command was sent to (1..255).
    since_utc_ns
        When the agent accepted it, UTC ns since 1970 (``1..2**63-1``): the newest wins.
    mission_time_s
        The mission time then (NaN before the mission starts).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.LATCH

    code: CommandCode
    by: int
    vehicle_id: int
    since_utc_ns: int
    mission_time_s: float = math.nan

    def __post_init__(self) -> None:
        c = "Latch"
        if self.code not in OPERATOR_CODES and self.code is not CommandCode.RELEASE:
            raise BadFieldError(
                f"{c}.code", f"must be HOLD, LAND, RTL, ABORT or RELEASE, got {self.code!r}"
            )
        if not is_ground_station_id(self.by):
            raise BadFieldError(f"{c}.by", f"must be a ground station id, got {self.by!r}")
        if not is_vehicle_id(self.vehicle_id):
            raise BadFieldError(f"{c}.vehicle_id", f"must be 1..255, got {self.vehicle_id!r}")
        _int_range(c, "since_utc_ns", self.since_utc_ns, 1, _I64_MAX)
        if not (math.isnan(self.mission_time_s) or math.isfinite(self.mission_time_s)):
            raise BadFieldError(
                f"{c}.mission_time_s", f"must be finite or NaN, got {self.mission_time_s!r}"
            )

    @property
    def is_set(self) -> bool:
        """Whether the latch is set (False: released)."""
        return self.code is not CommandCode.RELEASE

    def describe(self) -> str:
        """``ABORT by ground station 4242 to vehicle 3 at mission time 7.31 s``."""
        when = (
            "before the mission"
            if math.isnan(self.mission_time_s)
            else f"at mission time {self.mission_time_s:.2f} s"
        )
        what = "released" if not self.is_set else self.code.name
        return f"{what} by ground station {self.by} to vehicle {self.vehicle_id} {when}"


Body = Coord | Telemetry | MavlinkFrame | Command | Reply | Event | Pace | Latch
"""Any message body."""


@dataclass(frozen=True, slots=True)
class Envelope:
    """A decoded message: its header and its body."""

    header: Header
    body: Body


# --------------------------------------------------------------------------------------------
# Encoding

# Header: magic, version, type, fleet_tag, epoch, seq, sender_id, flags, mission_time_s.
_HEADER = struct.Struct("<2sBBIQIHHd")
_COORD = struct.Struct("<2sBBIQIHHddd")  # header + gamma, gamma_dot in one pack
_COORD_BODY = struct.Struct("<dd")
_TELEM_FIXED = struct.Struct("<BBBBBB2sIf3d3ddddd")
_LINK = struct.Struct("<BIIII")
_MAV_FIXED = struct.Struct("<BB")
_CMD_CODE = struct.Struct("<B")
_CMD_TAKEOFF = struct.Struct("<d")
_CMD_START = struct.Struct("<q")
_CMD_PACE = struct.Struct("<dd")
_REPLY_FIXED = struct.Struct("<BB")
_EVENT_FIXED = struct.Struct("<B")
_PACE_FIXED = struct.Struct("<IB3sq")  # changes, n_knots, reserved, changed_utc_ns
_PACE_KNOT = struct.Struct("<dd")  # t_s, rate
_LATCH = struct.Struct("<BxHBxxxqd")  # code, by, vehicle id, since_utc_ns, mission time
assert _HEADER.size == HEADER_SIZE
assert _COORD.size == HEADER_SIZE + _COORD_BODY.size


def _pack_header(h: Header, msg_type: int) -> bytes:
    return _HEADER.pack(
        MAGIC,
        PROTOCOL_VERSION,
        msg_type,
        h.fleet_tag,
        h.epoch,
        h.seq,
        h.sender_id,
        0,
        h.mission_time_s,
    )


def _enc_coord(h: Header, b: Coord) -> bytes:
    return _COORD.pack(
        MAGIC,
        PROTOCOL_VERSION,
        MsgType.COORD,
        h.fleet_tag,
        h.epoch,
        h.seq,
        h.sender_id,
        0,
        h.mission_time_s,
        b.gamma,
        b.gamma_dot,
    )


def _enc_telemetry(h: Header, b: Telemetry) -> bytes:
    parts = [
        _pack_header(h, MsgType.TELEMETRY),
        _TELEM_FIXED.pack(
            b.link_state,
            int(b.armed),
            b.landed_state,
            len(b.neighbours_used),
            len(b.links),
            b.phase,
            bytes((b.latch, 0)),
            b.custom_mode,
            b.battery_pct,
            *b.position_enu_m,
            *b.velocity_enu_m_s,
            b.gamma,
            b.gamma_dot,
            b.e_pf_m,
            b.alpha_bar,
        ),
    ]
    parts.extend(
        _LINK.pack(k.neighbour_id, k.received, k.dropped_by_schedule, k.dropped_by_loss, k.stale)
        for k in b.links
    )
    parts.append(bytes(b.neighbours_used))
    return b"".join(parts)


def _enc_mavlink(h: Header, b: MavlinkFrame) -> bytes:
    return b"".join(
        (_pack_header(h, MsgType.MAVLINK), _MAV_FIXED.pack(b.direction, b.vehicle_id), b.data)
    )


def _enc_command(h: Header, b: Command) -> bytes:
    head = _pack_header(h, MsgType.COMMAND) + _CMD_CODE.pack(b.code)
    if b.code is CommandCode.TAKEOFF:
        return head + _CMD_TAKEOFF.pack(b.alt_m)
    if b.code is CommandCode.START:
        return head + _CMD_START.pack(b.t0_utc_ns)
    if b.code is CommandCode.PACE:
        return head + _CMD_PACE.pack(b.rate, b.at_mission_time_s)
    return head


def _enc_reply(h: Header, b: Reply) -> bytes:
    code = 0 if b.code is None else b.code
    return b"".join(
        (_pack_header(h, MsgType.REPLY), _REPLY_FIXED.pack(b.status, code), b.message.encode())
    )


def _enc_event(h: Header, b: Event) -> bytes:
    return b"".join((_pack_header(h, MsgType.EVENT), _EVENT_FIXED.pack(b.level), b.text.encode()))


def _enc_pace(h: Header, b: Pace) -> bytes:
    knots = [v for pair in zip(b.knots_t_s, b.knots_rate, strict=True) for v in pair]
    return b"".join(
        (
            _pack_header(h, MsgType.PACE),
            _PACE_FIXED.pack(b.changes, len(b.knots_t_s), b"\0\0\0", b.changed_utc_ns),
            struct.pack(f"<{len(knots)}d", *knots),
        )
    )


def _enc_latch(h: Header, b: Latch) -> bytes:
    return _pack_header(h, MsgType.LATCH) + _LATCH.pack(
        b.code, b.by, b.vehicle_id, b.since_utc_ns, b.mission_time_s
    )


_ENCODERS: Final = {
    Coord: _enc_coord,
    Telemetry: _enc_telemetry,
    MavlinkFrame: _enc_mavlink,
    Command: _enc_command,
    Reply: _enc_reply,
    Event: _enc_event,
    Pace: _enc_pace,
    Latch: _enc_latch,
}


def encode(header: Header, body: Body) -> bytes:
    """The payload of ``body`` sent with ``header``.

    Both are validated when they are constructed, so encoding cannot produce a payload that
    :func:`decode` rejects.

    Raises
    ------
    TypeError
        If ``body`` is not one of the message dataclasses.
    """
    try:
        enc = _ENCODERS[type(body)]
    except KeyError:
        raise TypeError(f"not a tcpf message body: {type(body).__name__}") from None
    if type(header) is not Header:
        raise TypeError(f"header must be a Header, got {type(header).__name__}")
    return enc(header, body)


# --------------------------------------------------------------------------------------------
# Decoding


def _need(payload: bytes, offset: int, size: int, what: str) -> None:
    if len(payload) < offset + size:
        raise TruncatedError(f"{what} needs {offset + size} bytes, payload has {len(payload)}")


def _exact(payload: bytes, end: int, what: str) -> None:
    if len(payload) > end:
        raise TrailingBytesError(f"{what} ends at byte {end}, payload has {len(payload)}")


def _dec_coord(payload: bytes) -> Coord:
    _need(payload, HEADER_SIZE, _COORD_BODY.size, "Coord")
    _exact(payload, HEADER_SIZE + _COORD_BODY.size, "Coord")
    gamma, gamma_dot = _COORD_BODY.unpack_from(payload, HEADER_SIZE)
    return Coord(gamma, gamma_dot)


def _dec_telemetry(payload: bytes) -> Telemetry:
    off = HEADER_SIZE
    _need(payload, off, _TELEM_FIXED.size, "Telemetry")
    (
        link_state,
        armed,
        landed,
        n_used,
        n_links,
        phase,
        reserved,
        custom_mode,
        battery,
        pe,
        pn,
        pu,
        ve,
        vn,
        vu,
        gamma,
        gamma_dot,
        e_pf,
        alpha_bar,
    ) = _TELEM_FIXED.unpack_from(payload, off)
    if armed > 1:
        raise BadFieldError("Telemetry.armed", f"must be 0 or 1, got {armed}")
    if reserved[1] != 0:
        raise BadFieldError("Telemetry.reserved", f"byte 7 must be 0, got {reserved[1]}")
    off += _TELEM_FIXED.size
    end = off + n_links * _LINK.size + n_used
    _need(payload, 0, end, f"Telemetry with {n_links} links and {n_used} neighbour ids")
    _exact(payload, end, "Telemetry")
    links = tuple(
        LinkCounters(*_LINK.unpack_from(payload, off + i * _LINK.size)) for i in range(n_links)
    )
    off += n_links * _LINK.size
    used = tuple(payload[off:end])
    return Telemetry(
        link_state=link_state,
        custom_mode=custom_mode,
        armed=bool(armed),
        landed_state=landed,
        battery_pct=battery,
        position_enu_m=(pe, pn, pu),
        velocity_enu_m_s=(ve, vn, vu),
        gamma=gamma,
        gamma_dot=gamma_dot,
        e_pf_m=e_pf,
        alpha_bar=alpha_bar,
        neighbours_used=used,
        links=links,
        latch=reserved[0],
        phase=phase,
    )


def _dec_mavlink(payload: bytes) -> MavlinkFrame:
    _need(payload, HEADER_SIZE, _MAV_FIXED.size + 1, "MavlinkFrame")
    direction, vehicle_id = _MAV_FIXED.unpack_from(payload, HEADER_SIZE)
    return MavlinkFrame(vehicle_id, direction, bytes(payload[HEADER_SIZE + _MAV_FIXED.size :]))


def _dec_command(payload: bytes) -> Command:
    off = HEADER_SIZE
    _need(payload, off, 1, "Command")
    code = _enum("Command", "code", CommandCode, payload[off])
    off += 1
    if code is CommandCode.TAKEOFF:
        _need(payload, off, _CMD_TAKEOFF.size, "TAKEOFF")
        _exact(payload, off + _CMD_TAKEOFF.size, "TAKEOFF")
        (alt_m,) = _CMD_TAKEOFF.unpack_from(payload, off)
        return Command(code, alt_m=alt_m)
    if code is CommandCode.START:
        _need(payload, off, _CMD_START.size, "START")
        _exact(payload, off + _CMD_START.size, "START")
        (t0,) = _CMD_START.unpack_from(payload, off)
        return Command(code, t0_utc_ns=t0)
    if code is CommandCode.PACE:
        _need(payload, off, _CMD_PACE.size, "PACE")
        _exact(payload, off + _CMD_PACE.size, "PACE")
        rate, at = _CMD_PACE.unpack_from(payload, off)
        return Command(code, rate=rate, at_mission_time_s=at)
    _exact(payload, off, code.name)
    return Command(code)


def _dec_reply(payload: bytes) -> Reply:
    _need(payload, HEADER_SIZE, _REPLY_FIXED.size, "Reply")
    status, code = _REPLY_FIXED.unpack_from(payload, HEADER_SIZE)
    raw = bytes(payload[HEADER_SIZE + _REPLY_FIXED.size :])
    if len(raw) > MAX_TEXT_BYTES:
        raise BadFieldError("Reply.message", f"must be at most {MAX_TEXT_BYTES} UTF-8 bytes")
    return Reply(status, None if code == 0 else code, _decode_text("Reply", "message", raw))


def _dec_event(payload: bytes) -> Event:
    _need(payload, HEADER_SIZE, _EVENT_FIXED.size, "Event")
    (level,) = _EVENT_FIXED.unpack_from(payload, HEADER_SIZE)
    raw = bytes(payload[HEADER_SIZE + _EVENT_FIXED.size :])
    if len(raw) > MAX_TEXT_BYTES:
        raise BadFieldError("Event.text", f"must be at most {MAX_TEXT_BYTES} UTF-8 bytes")
    return Event(level, _decode_text("Event", "text", raw))


def _dec_pace(payload: bytes) -> Pace:
    off = HEADER_SIZE
    _need(payload, off, _PACE_FIXED.size, "Pace")
    changes, n, reserved, changed_ns = _PACE_FIXED.unpack_from(payload, off)
    if reserved != b"\0\0\0":
        raise BadFieldError("Pace.reserved", f"bytes 5-7 must be 0, got {reserved!r}")
    if n == 0:
        raise BadFieldError("Pace.knots_t_s", "must have at least one knot, got 0")
    off += _PACE_FIXED.size
    end = off + n * _PACE_KNOT.size
    _need(payload, 0, end, f"Pace with {n} knots")
    _exact(payload, end, "Pace")
    values = struct.unpack_from(f"<{2 * n}d", payload, off)
    return Pace(values[0::2], values[1::2], changes, changed_ns)


def _dec_latch(payload: bytes) -> Latch:
    off = HEADER_SIZE
    _need(payload, off, _LATCH.size, "Latch")
    _exact(payload, off + _LATCH.size, "Latch")
    code, by, vid, since, mt = _LATCH.unpack_from(payload, off)
    try:
        cc = CommandCode(code)
    except ValueError:
        raise BadFieldError("Latch.code", f"unknown command code {code}") from None
    return Latch(cc, by, vid, since, mt)


_DECODERS: Final = {
    MsgType.COORD: _dec_coord,
    MsgType.TELEMETRY: _dec_telemetry,
    MsgType.MAVLINK: _dec_mavlink,
    MsgType.COMMAND: _dec_command,
    MsgType.REPLY: _dec_reply,
    MsgType.EVENT: _dec_event,
    MsgType.PACE: _dec_pace,
    MsgType.LATCH: _dec_latch,
}


def decode(payload: bytes) -> Envelope:
    """Decode one payload.

    The checks run in this order, and the first failure raises: length of the version-stable
    prefix (3 bytes), magic, version, header length, message type, header fields, body.

    Raises
    ------
    TruncatedError, TrailingBytesError, BadMagicError, UnsupportedVersionError,
    UnknownTypeError, BadFieldError
        All subclasses of :class:`WireError`; nothing else is raised for any ``bytes`` input.
    """
    if len(payload) < 3:
        raise TruncatedError(f"payload of {len(payload)} bytes is shorter than magic + version")
    if payload[:2] != MAGIC:
        raise BadMagicError(f"payload starts with {bytes(payload[:2])!r}, expected {MAGIC!r}")
    if payload[2] not in SUPPORTED_VERSIONS:
        raise UnsupportedVersionError(payload[2])
    _need(payload, 0, HEADER_SIZE, "header")
    _, _, type_code, tag, epoch, seq, sender, flags, t = _HEADER.unpack_from(payload)
    dec = _DECODERS.get(type_code)
    if dec is None:
        raise UnknownTypeError(type_code)
    if flags != 0:
        raise BadFieldError("Header.flags", f"must be 0 in version 1, got {flags:#06x}")
    return Envelope(Header(tag, sender, epoch, seq, t), dec(payload))


# --------------------------------------------------------------------------------------------
# Replay and duplicate rejection


class ReplayGuard:
    """Accept each sender stream's messages once, in order; allow sender restarts.

    A *stream* is ``(sender_id, message type, channel)``, where the channel is the vehicle id
    in the key the message arrived on (the target vehicle of a command; 0 for mission-wide
    keys). Keying by channel keeps streams that Zenoh delivers on different threads (one per
    subscriber or queryable, e.g. two co-hosted vehicles' command queryables) independent.
    For each stream the guard remembers the last accepted ``(epoch, seq)``; a message is
    accepted iff

    * the stream is new, or
    * its epoch is larger than the stream's (the sender restarted: the stream restarts at
      whatever sequence number the new process sends), or
    * its epoch is equal and its sequence number is larger (gaps are losses, not errors).

    Everything else is rejected: equal or smaller sequence numbers in the same epoch
    (duplicates, reordering, replays) and older epochs (replays of a previous process).
    Equivalently: the accepted ``(epoch, seq)`` of a stream increase strictly in
    lexicographic order.

    Not thread-safe: the caller serialises :meth:`admit`.
    """

    __slots__ = ("_last",)

    def __init__(self) -> None:
        self._last: dict[tuple[int, int, int], tuple[int, int]] = {}

    def admit(self, msg_type: int, header: Header, channel: int = 0) -> str | None:
        """Record and accept ``header`` (return None), or return why it is rejected."""
        stream = (header.sender_id, msg_type, channel)
        last = self._last.get(stream)
        if last is not None:
            epoch, seq = last
            if header.epoch < epoch:
                return (
                    f"sender {header.sender_id}: epoch {header.epoch} is older than the "
                    f"current epoch {epoch} (replay of a previous process, or two senders "
                    "share this id)"
                )
            if header.epoch == epoch and header.seq <= seq:
                return (
                    f"sender {header.sender_id}: sequence {header.seq} is not after the last "
                    f"accepted {seq} (duplicate, reordered or replayed)"
                )
        self._last[stream] = (header.epoch, header.seq)
        return None

    def forget(self, sender_id: int) -> None:
        """Drop the state of every stream of ``sender_id``."""
        for stream in [s for s in self._last if s[0] == sender_id]:
            del self._last[stream]


# --------------------------------------------------------------------------------------------
# Key layout

# topic -> (message type, required direction for MAVLink)
_VEHICLE_TOPICS: Final[dict[str, MsgType]] = {
    "coord": MsgType.COORD,
    "telemetry": MsgType.TELEMETRY,
    "event": MsgType.EVENT,
    "mavlink/down": MsgType.MAVLINK,
    "mavlink/up": MsgType.MAVLINK,
    "pace": MsgType.PACE,
    "latch": MsgType.LATCH,
}
_MISSION_TOPICS: Final[dict[str, MsgType]] = {
    "event": MsgType.EVENT,
}
_TOPIC_OF_TYPE: Final = {
    Coord: "coord",
    Telemetry: "telemetry",
    Event: "event",
    Pace: "pace",
    Latch: "latch",
}


def fleet_prefix(fleet: str) -> str:
    """``tcpf/<fleet>``."""
    return f"{KEY_ROOT}/{check_fleet_name(fleet)}"


def command_key(fleet: str, vehicle_id: int) -> str:
    """Key of vehicle ``vehicle_id``'s command queryable: ``tcpf/<fleet>/<id>/cmd``."""
    if not is_vehicle_id(vehicle_id):
        raise ValueError(f"vehicle id must be in 1..255, got {vehicle_id!r}")
    return f"{fleet_prefix(fleet)}/{vehicle_id}/cmd"


def alive_key(fleet: str, sender_id: int) -> str:
    """Liveliness token key of a vehicle or ground station: ``tcpf/<fleet>/<id>/alive``."""
    if not (is_vehicle_id(sender_id) or is_ground_station_id(sender_id)):
        raise ValueError(f"sender id must be in 1..65535, got {sender_id!r}")
    return f"{fleet_prefix(fleet)}/{sender_id}/alive"


def _parse_id(segment: str) -> int | None:
    # Canonical decimal only: no sign, no leading zero, no whitespace.
    if not segment.isascii() or not segment.isdigit() or (segment[0] == "0"):
        return None
    value = int(segment)
    return value if value <= 65535 else None


def parse_alive_key(prefix: str, key: str) -> int | None:
    """Sender id of liveliness key ``key`` under ``prefix`` (``tcpf/<fleet>``), or None."""
    if not key.startswith(prefix + "/") or not key.endswith("/alive"):
        return None
    return _parse_id(key[len(prefix) + 1 : -len("/alive")])


def data_key(fleet: str, sender_id: int, body: Body) -> str:
    """The key on which ``sender_id`` publishes ``body``.

    ========================  =====================  ==========================================
    body                      sender                 key (under ``tcpf/<fleet>/``)
    ========================  =====================  ==========================================
    Coord, Telemetry          vehicle ``v``          ``v/coord``, ``v/telemetry``
    Pace, Latch               vehicle ``v``          ``v/pace``, ``v/latch``
    Event                     vehicle ``v``          ``v/event``
    Event                     ground station         ``mission/event``
    MavlinkFrame DOWN         vehicle ``v``          ``v/mavlink/down`` (``body.vehicle_id == v``)
    MavlinkFrame UP           ground station         ``v/mavlink/up`` (``v = body.vehicle_id``)
    ========================  =====================  ==========================================

    Raises
    ------
    ValueError
        If this sender may not publish this body (Command and Reply travel as queries).
    """
    prefix = fleet_prefix(fleet)
    kind = type(body)
    if kind is MavlinkFrame:
        if body.direction is Direction.DOWN:
            if sender_id != body.vehicle_id:
                raise ValueError(
                    f"downlink MAVLink of vehicle {body.vehicle_id} must be sent by that "
                    f"vehicle, not by sender {sender_id}"
                )
            return f"{prefix}/{body.vehicle_id}/mavlink/down"
        if not is_ground_station_id(sender_id):
            raise ValueError(f"uplink MAVLink must be sent by a ground station, not {sender_id}")
        return f"{prefix}/{body.vehicle_id}/mavlink/up"
    topic = _TOPIC_OF_TYPE.get(kind)
    if topic is None:
        raise ValueError(f"{kind.__name__} is not published (commands and replies are queries)")
    if is_vehicle_id(sender_id):
        return f"{prefix}/{sender_id}/{topic}"
    if kind is Event and is_ground_station_id(sender_id):
        return f"{prefix}/{MISSION_SEGMENT}/event"
    raise ValueError(f"sender {sender_id} may not publish {kind.__name__}")


def parse_data_key(prefix: str, key: str) -> tuple[int | None, str] | None:
    """Split a data key under ``prefix`` into ``(vehicle id or None for mission, topic)``.

    Returns None for any key outside the layout (unknown topic, non-canonical id, extra
    segments): the transport counts those as :attr:`DropReason.FOREIGN_KEY`.
    """
    if not key.startswith(prefix) or key[len(prefix) : len(prefix) + 1] != "/":
        return None
    segment, sep, topic = key[len(prefix) + 1 :].partition("/")
    if not sep:
        return None
    if segment == MISSION_SEGMENT:
        return (None, topic) if topic in _MISSION_TOPICS else None
    vehicle = _parse_id(segment)
    if vehicle is None or not is_vehicle_id(vehicle) or topic not in _VEHICLE_TOPICS:
        return None
    return vehicle, topic


def route_problem(
    vehicle: int | None, topic: str, header: Header, body: Body
) -> tuple[DropReason, str] | None:
    """Check that ``header.sender_id`` may send ``body`` on the parsed key ``(vehicle, topic)``.

    Returns None if it may, else the reason and an explanation. Assumes ``(vehicle, topic)``
    came from :func:`parse_data_key`.
    """
    expected = _MISSION_TOPICS[topic] if vehicle is None else _VEHICLE_TOPICS[topic]
    if body.MSG_TYPE is not expected:
        return (
            DropReason.FOREIGN_KEY,
            f"{body.MSG_TYPE.name} message on a {topic!r} key (expects {expected.name})",
        )
    sender = header.sender_id
    if vehicle is None:
        if not is_ground_station_id(sender):
            return (
                DropReason.SPOOFED_SENDER,
                f"sender {sender} on a mission key (ground stations only: 256..65535)",
            )
        return None
    if topic == "mavlink/up":
        if body.direction is not Direction.UP or body.vehicle_id != vehicle:
            return DropReason.FOREIGN_KEY, "MAVLink frame does not match its uplink key"
        if not is_ground_station_id(sender):
            return (
                DropReason.SPOOFED_SENDER,
                f"uplink MAVLink for vehicle {vehicle} from non-ground-station sender {sender}",
            )
        return None
    if sender != vehicle:
        return (
            DropReason.SPOOFED_SENDER,
            f"sender id {sender} in the payload, vehicle {vehicle} in the key",
        )
    if topic == "mavlink/down" and (
        body.direction is not Direction.DOWN or body.vehicle_id != vehicle
    ):
        return DropReason.FOREIGN_KEY, "MAVLink frame does not match its downlink key"
    return None
