"""Minimal MAVLink framing for the bridge: delimit frames, read their target, build a HEARTBEAT.

Pure (no pymavlink, no I/O). The ground-side MAVLink bridge (:mod:`tcpf_gcs.gcs.bridge`) routes
every frame a ground station sends to the vehicle it is for; that needs only the frame's header
and its ``target_system`` field, not a full decoder. This module

* splits a UDP datagram into MAVLink 1 (``0xFE``) and MAVLink 2 (``0xFD``) frames, skipping
  bytes that do not start a frame (counted, never raised): :func:`split_frames`;
* reads ``target_system`` from a frame's payload at the byte offset the common dialect gives
  the message (:data:`TARGET_SYSTEM_OFFSETS`; MAVLink 2 truncates trailing zero bytes, so an
  offset beyond the payload reads 0 = broadcast); a message without a target field (HEARTBEAT,
  telemetry) is a broadcast: :func:`target_system`;
* groups a datagram's frames by destination vehicle: :func:`route_datagram`, and packs frames
  into messages of bounded size: :func:`pack_frames`;
* frames a HEARTBEAT of the bridge itself (x25 CRC with the message's CRC_EXTRA):
  :func:`heartbeat_frame`.

CRCs of received frames are not checked here: the vehicle's autopilot checks them (and the
signatures) and drops what is corrupt; the bridge forwards a ground station's bytes unchanged.

:data:`TARGET_SYSTEM_OFFSETS` is generated from pymavlink's common dialect (every message with
a ``target_system`` field, its offset in the wire-ordered payload);
``tests/gcs/test_mavlink_frames.py`` regenerates it and fails if it is stale.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable
from dataclasses import dataclass
from typing import Final

__all__ = [
    "BROADCAST",
    "HEARTBEAT_CRC_EXTRA",
    "MAVLINK1_MAGIC",
    "MAVLINK2_MAGIC",
    "TARGET_SYSTEM_OFFSETS",
    "FrameInfo",
    "RoutedDatagram",
    "heartbeat_frame",
    "pack_frames",
    "route_datagram",
    "split_frames",
    "target_system",
    "x25_crc",
]

MAVLINK1_MAGIC: Final = 0xFE
"""First byte of a MAVLink 1 frame."""
MAVLINK2_MAGIC: Final = 0xFD
"""First byte of a MAVLink 2 frame."""
BROADCAST: Final = 0
"""``target_system`` 0: every system."""
HEARTBEAT_CRC_EXTRA: Final = 50
"""CRC_EXTRA of HEARTBEAT (message id 0)."""

_V1_HEADER = 6  # magic len seq sys comp msgid
_V2_HEADER = 10  # magic len incompat compat seq sys comp msgid(3)
_CRC_LEN = 2
_SIGNATURE_LEN = 13
_IFLAG_SIGNED = 0x01

# >>> generated from pymavlink.dialects.v20.common: message id -> offset of target_system >>>
TARGET_SYSTEM_OFFSETS: Final[dict[int, int]] = {
    4: 12,  # PING
    5: 0,  # CHANGE_OPERATOR_CONTROL
    11: 4,  # SET_MODE
    20: 2,  # PARAM_REQUEST_READ
    21: 0,  # PARAM_REQUEST_LIST
    23: 4,  # PARAM_SET
    37: 4,  # MISSION_REQUEST_PARTIAL_LIST
    38: 4,  # MISSION_WRITE_PARTIAL_LIST
    39: 32,  # MISSION_ITEM
    40: 2,  # MISSION_REQUEST
    41: 2,  # MISSION_SET_CURRENT
    43: 0,  # MISSION_REQUEST_LIST
    44: 2,  # MISSION_COUNT
    45: 0,  # MISSION_CLEAR_ALL
    47: 0,  # MISSION_ACK
    48: 12,  # SET_GPS_GLOBAL_ORIGIN
    50: 18,  # PARAM_MAP_RC
    51: 2,  # MISSION_REQUEST_INT
    54: 24,  # SAFETY_SET_ALLOWED_AREA
    66: 2,  # REQUEST_DATA_STREAM
    70: 16,  # RC_CHANNELS_OVERRIDE
    73: 32,  # MISSION_ITEM_INT
    75: 30,  # COMMAND_INT
    76: 30,  # COMMAND_LONG
    77: 8,  # COMMAND_ACK
    82: 36,  # SET_ATTITUDE_TARGET
    84: 50,  # SET_POSITION_TARGET_LOCAL_NED
    86: 50,  # SET_POSITION_TARGET_GLOBAL_INT
    110: 1,  # FILE_TRANSFER_PROTOCOL
    117: 4,  # LOG_REQUEST_LIST
    119: 10,  # LOG_REQUEST_DATA
    121: 0,  # LOG_ERASE
    122: 0,  # LOG_REQUEST_END
    123: 0,  # GPS_INJECT_DATA
    139: 41,  # SET_ACTUATOR_CONTROL_TARGET
    243: 52,  # SET_HOME_POSITION
    248: 3,  # V2_EXTENSION
    256: 8,  # SETUP_SIGNING
    258: 0,  # PLAY_TUNE
    266: 2,  # LOGGING_DATA
    267: 2,  # LOGGING_DATA_ACKED
    268: 2,  # LOGGING_ACK
    282: 32,  # GIMBAL_MANAGER_SET_ATTITUDE
    284: 30,  # GIMBAL_DEVICE_SET_ATTITUDE
    285: 38,  # GIMBAL_DEVICE_ATTITUDE_STATUS
    286: 50,  # AUTOPILOT_STATE_FOR_GIMBAL_DEVICE
    287: 20,  # GIMBAL_MANAGER_SET_PITCHYAW
    288: 20,  # GIMBAL_MANAGER_SET_MANUAL_CONTROL
    296: 36,  # GLOBAL_POSITION_SENSOR
    320: 2,  # PARAM_EXT_REQUEST_READ
    321: 0,  # PARAM_EXT_REQUEST_LIST
    323: 0,  # PARAM_EXT_SET
    345: 2,  # PARAM_ERROR
    385: 2,  # TUNNEL
    386: 4,  # CAN_FRAME
    387: 4,  # CANFD_FRAME
    388: 32,  # CAN_FILTER_MODIFY
    12900: 0,  # OPEN_DRONE_ID_BASIC_ID
    12901: 30,  # OPEN_DRONE_ID_LOCATION
    12902: 4,  # OPEN_DRONE_ID_AUTHENTICATION
    12903: 0,  # OPEN_DRONE_ID_SELF_ID
    12904: 28,  # OPEN_DRONE_ID_SYSTEM
    12905: 0,  # OPEN_DRONE_ID_OPERATOR_ID
    12915: 0,  # OPEN_DRONE_ID_MESSAGE_PACK
    12919: 16,  # OPEN_DRONE_ID_SYSTEM_UPDATE
}
# <<< generated <<<
"""Byte offset of ``target_system`` in the (wire-ordered) payload of each common message that
has one; messages not listed have no target and are broadcasts."""


@dataclass(frozen=True, slots=True)
class FrameInfo:
    """One delimited MAVLink frame of a datagram.

    Parameters
    ----------
    start, length
        Where the frame lies in the datagram (bytes, including header, CRC and signature).
    version
        1 or 2.
    msgid
        Message id.
    sysid, compid
        Sender system and component.
    target_system
        The message's ``target_system`` (0: broadcast, also for messages without one).
    """

    start: int
    length: int
    version: int
    msgid: int
    sysid: int
    compid: int
    target_system: int


def target_system(msgid: int, payload: bytes | memoryview) -> int:
    """``target_system`` of message ``msgid`` with wire payload ``payload`` (0 if it has none).

    A MAVLink 2 payload may be truncated after its last non-zero byte: a field beyond the end
    is zero.
    """
    off = TARGET_SYSTEM_OFFSETS.get(msgid)
    if off is None or off >= len(payload):
        return BROADCAST
    return int(payload[off])


def _next_magic(data: bytes, start: int) -> int:
    j1 = data.find(b"\xfd", start)
    j2 = data.find(b"\xfe", start)
    js = [j for j in (j1, j2) if j >= 0]
    return min(js) if js else -1


def split_frames(data: bytes) -> tuple[list[FrameInfo], int]:
    """Delimit the MAVLink frames of one datagram.

    Returns
    -------
    frames
        Every complete frame, in order.
    skipped
        How many stretches of bytes could not be read as a frame (garbage before a magic byte,
        an unknown incompatibility flag, a frame cut short by the end of the datagram).
    """
    frames: list[FrameInfo] = []
    skipped = 0
    n = len(data)
    i = 0
    while 0 <= i < n:
        b = data[i]
        if b == MAVLINK2_MAGIC and n - i >= _V2_HEADER + _CRC_LEN:
            plen, flags = data[i + 1], data[i + 2]
            if flags & ~_IFLAG_SIGNED:
                skipped += 1
                i = _next_magic(data, i + 1)
                continue
            flen = _V2_HEADER + plen + _CRC_LEN + (_SIGNATURE_LEN if flags & _IFLAG_SIGNED else 0)
            if i + flen <= n:
                msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
                payload = memoryview(data)[i + _V2_HEADER : i + _V2_HEADER + plen]
                frames.append(
                    FrameInfo(
                        i, flen, 2, msgid, data[i + 5], data[i + 6], target_system(msgid, payload)
                    )
                )
                i += flen
                continue
        elif b == MAVLINK1_MAGIC and n - i >= _V1_HEADER + _CRC_LEN:
            plen = data[i + 1]
            flen = _V1_HEADER + plen + _CRC_LEN
            if i + flen <= n:
                msgid = data[i + 5]
                payload = memoryview(data)[i + _V1_HEADER : i + _V1_HEADER + plen]
                frames.append(
                    FrameInfo(
                        i, flen, 1, msgid, data[i + 3], data[i + 4], target_system(msgid, payload)
                    )
                )
                i += flen
                continue
        skipped += 1
        i = _next_magic(data, i + 1)
    return frames, skipped


@dataclass(frozen=True)
class RoutedDatagram:
    """A ground station's datagram split by destination (:func:`route_datagram`).

    Parameters
    ----------
    per_vehicle
        The frames to forward to each vehicle, in their original order, unchanged.
    frames
        Complete frames in the datagram.
    unparseable
        Stretches of bytes that were not frames (dropped).
    unknown_target
        Frames addressed to a system that is not a known vehicle (dropped).
    """

    per_vehicle: dict[int, tuple[bytes, ...]]
    frames: int
    unparseable: int
    unknown_target: int


def route_datagram(data: bytes, vehicles: Collection[int]) -> RoutedDatagram:
    """Route each frame of ``data`` to its target vehicle; broadcasts go to every vehicle.

    Parameters
    ----------
    data
        One datagram from a ground station.
    vehicles
        The vehicle ids (= MAVLink system ids) the bridge can reach.
    """
    frames, skipped = split_frames(data)
    parts: dict[int, list[bytes]] = {}
    unknown = 0
    for f in frames:
        raw = data[f.start : f.start + f.length]
        if f.target_system == BROADCAST:
            for v in vehicles:
                parts.setdefault(v, []).append(raw)
        elif f.target_system in vehicles:
            parts.setdefault(f.target_system, []).append(raw)
        else:
            unknown += 1
    return RoutedDatagram(
        {v: tuple(p) for v, p in sorted(parts.items())}, len(frames), skipped, unknown
    )


def pack_frames(frames: Iterable[bytes], limit: int) -> list[bytes]:
    """Concatenate ``frames`` into as few chunks of at most ``limit`` bytes as possible,
    cutting only between frames (a frame longer than ``limit`` is a chunk of its own)."""
    chunks: list[bytes] = []
    current: list[bytes] = []
    size = 0
    for f in frames:
        if current and size + len(f) > limit:
            chunks.append(b"".join(current))
            current, size = [], 0
        current.append(f)
        size += len(f)
    if current:
        chunks.append(b"".join(current))
    return chunks


def x25_crc(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX (x25) of ``data``, continuing from ``crc``."""
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def heartbeat_frame(
    sysid: int,
    compid: int,
    seq: int,
    *,
    mav_type: int = 6,
    autopilot: int = 8,
    base_mode: int = 0,
    custom_mode: int = 0,
    system_status: int = 4,
) -> bytes:
    """An unsigned MAVLink 2 HEARTBEAT frame.

    The defaults describe a ground station: ``MAV_TYPE_GCS`` (6), ``MAV_AUTOPILOT_INVALID``
    (8), ``MAV_STATE_ACTIVE`` (4), MAVLink version 3.
    """
    for name, value, hi in (("sysid", sysid, 255), ("compid", compid, 255), ("seq", seq, 255)):
        if not 0 <= value <= hi:
            raise ValueError(f"{name} must be in 0..{hi}, got {value}")
    payload = custom_mode.to_bytes(4, "little") + bytes(
        (mav_type, autopilot, base_mode, system_status, 3)
    )
    header = bytes((MAVLINK2_MAGIC, len(payload), 0, 0, seq, sysid, compid, 0, 0, 0))
    crc = x25_crc(header[1:] + payload)
    crc = x25_crc(bytes((HEARTBEAT_CRC_EXTRA,)), crc)
    return header + payload + crc.to_bytes(2, "little")
